// The floor plan (the server's plan.svg, in site metres with y flipped) and the answer drawn
// on it: the estimate, its uncertainty ellipse, the landmarks used and their bearing lines.

const SVG = "http://www.w3.org/2000/svg";
const DEG = Math.PI / 180;
const GAUSSIAN_68_D2 = 2.279; // chi-square(2 dof) at 68%, when the answer states no region

// `level`: which floor of a site with several (undefined: the lowest).
export async function loadPlan(container, site, level) {
  const query = level === undefined ? "" : `?level=${encodeURIComponent(level)}`;
  const detail = await fetch(`/v1/sites/${encodeURIComponent(site)}${query}`).then(jsonOrThrow);
  const svgText = await fetch(detail.plan.svg).then((r) => r.text());
  const doc = new DOMParser().parseFromString(svgText, "image/svg+xml");
  const svg = document.importNode(doc.documentElement, true);
  container.replaceChildren(svg);
  const overlay = element("g", { id: "answer" });
  svg.append(overlay);
  const landmarks = new Map(detail.landmarks.map((lm) => [lm.id, lm]));
  const [x0, y0, x1, y1] = detail.plan.bounds_m;
  return { svg, overlay, landmarks, size: Math.max(x1 - x0, y1 - y0), detail, level: detail.level };
}

// Draw one locate answer (the JSON of `sweeploc locate --json`) on a loaded plan.
export function drawAnswer(plan, answer) {
  const { overlay, landmarks, size } = plan;
  overlay.replaceChildren();
  const line = size / 300;
  const at = answer.success ? answer.xy_m : null;
  const bias = Number.isFinite(answer.compass_bias_deg) ? answer.compass_bias_deg : 0;
  const errors = answer.compass_errors_deg || {};
  for (const used of answer.landmarks || []) {
    const lm = landmarks.get(used.id);
    if (!lm || !Number.isFinite(used.bearing_deg)) continue;
    // The viewer saw the board at its bearing, so the viewer is on the reverse ray; remove
    // the compass error the fit estimated so the lines meet where the fit put the estimate.
    const bearing = used.bearing_deg - (errors[used.id] ?? bias) + 180;
    const reach = at ? 1.15 * Math.hypot(at[0] - lm.xy_m[0], at[1] - lm.xy_m[1]) : size;
    const end = [lm.xy_m[0] + reach * Math.sin(bearing * DEG), lm.xy_m[1] + reach * Math.cos(bearing * DEG)];
    overlay.append(element("line", {
      class: used.inlier === false && answer.success ? "bearing outlier" : "bearing",
      x1: lm.xy_m[0], y1: -lm.xy_m[1], x2: end[0], y2: -end[1], "stroke-width": line,
    }));
    const mark = plan.svg.querySelector(`g.landmark[data-id="${CSS.escape(used.id)}"]`);
    mark?.classList.add("used");
  }
  if (!at) return;
  // The 68% region the answer states: the covariance's ellipse out to its d2 bound.
  const d2 = answer.regions?.["68"]?.d2 ?? GAUSSIAN_68_D2;
  const ellipse = ellipseOf(answer.covariance_m2, answer.uncertainty_m, Math.sqrt(d2));
  if (ellipse) {
    overlay.append(element("ellipse", {
      class: "ellipse", cx: at[0], cy: -at[1], rx: ellipse.rx, ry: ellipse.ry,
      // SVG rotates clockwise on screen; with y flipped a map angle turns the other way.
      transform: `rotate(${-ellipse.angleDeg} ${at[0]} ${-at[1]})`, "stroke-width": line / 2,
    }));
  }
  overlay.append(element("circle", {
    class: "estimate", cx: at[0], cy: -at[1], r: size / 120, "stroke-width": line,
  }));
}

export function clearAnswer(plan) {
  plan.overlay.replaceChildren();
  for (const mark of plan.svg.querySelectorAll("g.landmark.used")) mark.classList.remove("used");
}

// The 68% ellipse of a 2x2 covariance (m^2): semi-axes in metres and the major axis's angle
// from the map's +x axis, counter-clockwise; a circle of `radius` when there is none.
function ellipseOf(cov, radius, scale) {
  if (Array.isArray(cov) && cov.length === 2) {
    const [[a, b], [, d]] = cov;
    const mean = (a + d) / 2;
    const spread = Math.hypot((a - d) / 2, b);
    const major = mean + spread;
    const minor = Math.max(mean - spread, 0);
    if (Number.isFinite(major) && major > 0) {
      return {
        rx: scale * Math.sqrt(major),
        ry: scale * Math.sqrt(minor),
        angleDeg: 0.5 * Math.atan2(2 * b, a - d) / DEG,
      };
    }
  }
  return Number.isFinite(radius) && radius > 0 ? { rx: radius, ry: radius, angleDeg: 0 } : null;
}

function element(name, attributes) {
  const node = document.createElementNS(SVG, name);
  for (const [key, value] of Object.entries(attributes)) node.setAttribute(key, value);
  return node;
}

async function jsonOrThrow(response) {
  const body = await response.json();
  if (!response.ok) throw new Error(body?.error?.message || `HTTP ${response.status}`);
  return body;
}
