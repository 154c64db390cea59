// The phone page: one button that walks a visitor through camera and compass permission, an
// 8-second sweep, the upload and the answer on the floor plan.

import { askPermission, CompassLog } from "./compass.js";
import { explainError, explainFailure } from "./messages.js";
import { clearAnswer, drawAnswer, loadPlan } from "./plan.js";
import { openCamera, SweepRecorder } from "./recorder.js";
import { FrameClock, headingLog } from "./timing.js";

const MAX_SWEEP_MS = 8000;
const MIN_SWEEP_MS = 2000;
const TOO_FAST_DEG_S = 120; // faster than this blurs the signs
const TAIL_MS = 300; // headings logged after the recording ends, so the log covers the video

const $ = (id) => document.getElementById(id);
const ui = {
  go: $("go"), status: $("status"), camera: $("camera"), preview: $("preview"),
  plan: $("plan"), site: $("site"), ring: $("turned"), turnLabel: $("turn-label"),
  progress: $("progress"), bar: $("progress-bar"),
};

const state = {
  site: null, plan: null, stream: null, clock: null, compass: null, recorder: null, step: null,
};

function say(text, kind = "") {
  ui.status.textContent = text;
  ui.status.className = kind;
}

function button(label, action, { recording = false, enabled = true } = {}) {
  ui.go.textContent = label;
  ui.go.classList.toggle("recording", recording);
  ui.go.disabled = !enabled;
  state.step = action;
}

ui.go.addEventListener("click", () => state.step?.());

// -- 1. the venue ------------------------------------------------------------------------

async function loadSites() {
  const response = await fetch("/v1/sites");
  const sites = (await response.json()).sites.filter((site) => site.built);
  if (!sites.length) throw new Error("This server has no venue ready yet.");
  const wanted = new URLSearchParams(location.search).get("site");
  ui.site.replaceChildren(...sites.map((site) => new Option(site.title || site.name, site.name)));
  ui.site.value = sites.some((site) => site.name === wanted) ? wanted : sites[0].name;
  ui.site.hidden = sites.length < 2;
  ui.site.addEventListener("change", () => showSite(ui.site.value));
  await showSite(ui.site.value);
}

async function showSite(name) {
  state.site = name;
  state.plan = await loadPlan(ui.plan, name);
  ui.plan.hidden = false;
}

// -- 2. camera and compass (from a tap: iOS asks for both only then) ------------------------

async function startCamera() {
  button("Starting…", null, { enabled: false });
  try {
    await askPermission();
    state.compass ??= new CompassLog();
    state.compass.start();
    state.stream ??= await openCamera(ui.preview);
    state.clock ??= new FrameClock(ui.preview);
    state.clock.start();
    ui.camera.hidden = false;
    ui.plan.hidden = true;
    await state.compass.firstHeading();
  } catch (error) {
    say(error.message, "error");
    button("Try again", startCamera);
    return;
  }
  aim();
}

function aim() {
  ui.camera.hidden = false;
  ui.plan.hidden = true;
  showTurn(0);
  say("Hold the phone upright in front of you. Tap, then turn slowly on the spot, keeping the shop signs in view.");
  button("Start sweep", startSweep);
}

// -- 3. the sweep --------------------------------------------------------------------------

async function startSweep() {
  const recorder = new SweepRecorder(state.stream, state.clock);
  state.recorder = recorder;
  button("Stop", null, { recording: true, enabled: false });
  await recorder.start();
  const startedAt = performance.now();
  const first = state.compass.samples.at(-1)?.[1] ?? 0;
  let turned = 0, previous = first, lastTime = startedAt;
  const follow = (heading) => {
    const step = ((heading - previous + 540) % 360) - 180;
    const now = performance.now();
    const speed = Math.abs(step) / Math.max((now - lastTime) / 1000, 1e-3);
    turned += step;
    previous = heading;
    lastTime = now;
    showTurn(turned);
    const advice = speed > TOO_FAST_DEG_S ? "Slower, please" : "Turn slowly, keep the signs in view";
    ui.turnLabel.textContent = `${Math.round(Math.min(Math.abs(turned), 360))}° · ${advice}`;
  };
  state.compass.onHeading(follow);
  const finish = async () => {
    clearTimeout(timer);
    state.compass.listeners.delete(follow);
    button("Finishing…", null, { enabled: false });
    const clip = await recorder.stop();
    await new Promise((resolve) => setTimeout(resolve, TAIL_MS));
    await upload(clip);
  };
  const timer = setTimeout(finish, MAX_SWEEP_MS);
  setTimeout(() => { if (state.recorder === recorder) button("Stop", finish, { recording: true }); }, MIN_SWEEP_MS);
  say("Sweeping… the recording stops by itself after 8 seconds.");
}

function showTurn(degrees) {
  ui.ring.style.strokeDasharray = `${Math.min(Math.abs(degrees), 360)} 360`;
  if (!degrees) ui.turnLabel.textContent = "";
}

// -- 4. upload and answer ---------------------------------------------------------------------

async function upload(clip) {
  state.recorder = null;
  const log = headingLog(state.compass, clip.timing, clip.stoppedAt);
  const form = new FormData();
  const suffix = clip.type.includes("mp4") ? "mp4" : "webm";
  form.append("video", clip.blob, `sweep.${suffix}`);
  form.append("compass", new Blob([JSON.stringify(log)], { type: "application/json" }), "headings.json");
  say("Sending the sweep…");
  ui.progress.hidden = false;
  ui.bar.style.width = "0";
  let answer;
  try {
    answer = await send(`/v1/sites/${encodeURIComponent(state.site)}/locate`, form);
  } catch (error) {
    showProblem(error.explanation || { what: "The sweep could not be sent.", tryThis: "Check the connection and try again.", detail: String(error) });
    return;
  } finally {
    ui.progress.hidden = true;
  }
  try {
    await showAnswer(answer);
  } catch (error) { // the floor's plan did not load: the answer is still the answer
    showProblem({ what: "The floor plan could not be loaded.", tryThis: "Try again.", detail: String(error) });
  }
}

// fetch() reports no upload progress; XMLHttpRequest does.
function send(url, form) {
  return new Promise((resolve, reject) => {
    const request = new XMLHttpRequest();
    request.open("POST", url);
    request.responseType = "json";
    request.upload.onprogress = (event) => {
      if (event.lengthComputable) ui.bar.style.width = `${(100 * event.loaded) / event.total}%`;
      if (event.loaded === event.total) say("Finding you on the plan…");
    };
    request.onload = () => {
      if (request.status === 200) return resolve(request.response);
      const error = new Error(`HTTP ${request.status}`);
      error.explanation = explainError(request.status, request.response?.error);
      reject(error);
    };
    request.onerror = () => reject(new Error("network error"));
    request.send(form);
  });
}

async function showAnswer(answer) {
  ui.camera.hidden = true;
  ui.plan.hidden = false;
  const level = answer.success ? answer.level : undefined; // a site with several floors
  if (level && level.id !== state.plan.level) state.plan = await loadPlan(ui.plan, state.site, level.id);
  clearAnswer(state.plan);
  drawAnswer(state.plan, answer);
  if (answer.success) {
    const [x, y] = answer.xy_m;
    const within = answer.uncertainty_m ? ` within about ${answer.uncertainty_m.toFixed(1)} m` : "";
    const floor = level ? ` on ${level.name}` : "";
    say(`You are here${floor}: the red dot (${x.toFixed(1)} m, ${y.toFixed(1)} m)${within}.`, "ok");
  } else {
    showProblem(explainFailure(answer.reason));
  }
  button("Sweep again", startCamera);
}

function showProblem({ what, tryThis, detail }) {
  ui.camera.hidden = true;
  ui.plan.hidden = false;
  say(`${what} ${tryThis}`, "error");
  ui.status.title = detail || "";
  button("Sweep again", startCamera);
}

// -- start -----------------------------------------------------------------------------------

loadSites()
  .then(() => button("Find me", startCamera))
  .catch((error) => { say(error.message, "error"); button("Reload", () => location.reload()); });
