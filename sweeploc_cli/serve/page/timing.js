// Putting the compass on the video's clock (docs/serve.md, "Timing").
//
// Measured in Chromium (MediaRecorder, WebM and MP4): a recording's time 0 is the capture time
// of its first frame, and that frame is the first one captured after recorder.start() is
// called; every later frame's time is its capture time minus that one's, to about 1 ms.
// requestVideoFrameCallback gives each frame's capture time on the performance.now() clock,
// and each orientation event's timeStamp is on the same clock, so
//
//     heading time on the video's clock = (event.timeStamp - C0) / 1000 s
//
// with C0 the capture time of the recording's first frame. The start event is no use: it
// fires 10-180 ms after that frame. Without capture times (browsers that do not give them)
// C0 falls back to the start call plus half a frame period (good to about +-17 ms).

const KEEP_FRAMES = 600; // 20 s of frame times at 30 fps
const LOG_BEFORE_MS = 1000; // headings kept before the video's start and after its end
const LOG_AFTER_MS = 1000;
const READING_PERIOD_MS = 1000 / 60; // how often Chromium reads the orientation sensor
const HELD_GAP_MS = 3 * READING_PERIOD_MS;

export class FrameClock {
  constructor(video) {
    this.video = video;
    this.frames = []; // [captureTime or null, presentedFrames, callback time]
    this.running = false;
    this.supported = typeof video.requestVideoFrameCallback === "function";
  }

  start() {
    if (this.running || !this.supported) return;
    this.running = true;
    const onFrame = (now, meta) => {
      this.frames.push([meta.captureTime ?? null, meta.presentedFrames, now]);
      if (this.frames.length > KEEP_FRAMES) this.frames.splice(0, this.frames.length - KEEP_FRAMES);
      for (const waiter of this.waiters.splice(0)) waiter(now);
      if (this.running) this.video.requestVideoFrameCallback(onFrame);
    };
    this.waiters = [];
    this.video.requestVideoFrameCallback(onFrame);
  }

  stop() { this.running = false; }

  // Resolves just after a frame arrives, so that a recorder started then begins with the
  // next frame (the widest margin on either side of the start call).
  nextFrame(timeoutMs = 200) {
    if (!this.running) return Promise.resolve();
    return new Promise((resolve) => {
      this.waiters.push(resolve);
      setTimeout(resolve, timeoutMs);
    });
  }

  period() {
    const steps = [];
    for (let i = 1; i < this.frames.length; i++) {
      const [a, fa] = this.frames[i - 1], [b, fb] = this.frames[i];
      if (a !== null && b !== null && fb - fa === 1) steps.push(b - a);
    }
    if (!steps.length) return 1000 / 30;
    steps.sort((x, y) => x - y);
    return steps[Math.floor(steps.length / 2)];
  }

  // Where the recording's time 0 lies on the performance.now() clock, and how it was found.
  videoStart(startCalledAt) {
    const period = this.period();
    const first = this.frames.find(([t]) => t !== null && t > startCalledAt);
    if (!first) {
      return { video_start_ms: startCalledAt + period / 2, method: "start call", period_ms: period };
    }
    // The camera captures a frame every period, and the call comes just after one arrived: a
    // first frame more than 1.25 periods after the call means the callback missed the one
    // before it, which was the recording's first.
    let captured = first[0];
    let method = "capture time";
    while (captured - period > startCalledAt + period / 4) {
      captured -= period;
      method = "capture time, missed frame";
    }
    return { video_start_ms: captured, method, period_ms: period };
  }
}

// The heading log the server reads (sweeploc.browser_headings v1): samples on the video's
// clock, from a second before the video to a second after it.
export function headingLog(compass, timing, recordedUntilMs) {
  const start = timing.video_start_ms;
  const window = compass.samples.filter(
    ([t]) => t >= start - LOG_BEFORE_MS && t <= recordedUntilMs + LOG_AFTER_MS);
  const kept = withHeldReadings(window, performance.now());
  return {
    schema: "sweeploc.browser_headings",
    schema_version: 1,
    source: compass.source || "unknown",
    samples: kept.map(([t, heading]) => [round((t - start) / 1000, 4), round(heading, 3)]),
    timing: {
      method: timing.method,
      period_ms: round(timing.period_ms, 2),
      video_start_ms: round(start, 1),
      start_call_ms: round(timing.start_call_ms, 1),
      user_agent: navigator.userAgent.slice(0, 64),
    },
  };
}

// Orientation events fire only when the reading changes (by more than about 0.1 degree in
// Chromium, which reads the sensor at 60 Hz): a phone held still sends none for a while.
// A gap therefore means the heading held, until one reading period before the next event;
// and the last heading held until the log is taken.
function withHeldReadings(samples, now) {
  const out = [];
  for (const [t, heading] of samples) {
    const previous = out.at(-1);
    if (previous && t - previous[0] > HELD_GAP_MS) out.push([t - READING_PERIOD_MS, previous[1]]);
    out.push([t, heading]);
  }
  const last = out.at(-1);
  if (last && now > last[0] + READING_PERIOD_MS) out.push([now, last[1]]);
  return out;
}

function round(value, digits) {
  const scale = 10 ** digits;
  return Math.round(value * scale) / scale;
}
