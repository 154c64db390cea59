// The phone's compass: the rear camera's heading (degrees clockwise from north), each reading
// stamped with its event's own time (the performance.now() clock).

const DEG = Math.PI / 180;
const MAX_SAMPLES = 7200; // two minutes at 60 Hz: a sweep needs the last ten seconds

// The rear camera looks along the device's -z axis. With the W3C DeviceOrientation rotation
// R = Rz(alpha) Rx(beta) Ry(gamma) from the device to the earth frame (x east, y north, z up),
// that direction is minus R's third column. Held upright (beta 90, gamma 0) this is
// (360 - alpha) mod 360; the full form keeps a tilted or rolled phone right too.
export function rearCameraHeading(alpha, beta, gamma) {
  const [sa, ca] = [Math.sin(alpha * DEG), Math.cos(alpha * DEG)];
  const [sb, cb] = [Math.sin(beta * DEG), Math.cos(beta * DEG)];
  const [sg, cg] = [Math.sin(gamma * DEG), Math.cos(gamma * DEG)];
  const east = -(cg * sa * sb + ca * sg);
  const north = ca * cg * sb - sa * sg;
  if (Math.hypot(east, north) < 0.2) return null; // camera at the floor or the ceiling
  return ((Math.atan2(east, north) / DEG) % 360 + 360) % 360;
}

export class CompassError extends Error {}

// Ask for the orientation sensor; must be called from a tap (iOS asks the visitor then).
export async function askPermission() {
  const ask = globalThis.DeviceOrientationEvent?.requestPermission;
  if (typeof ask === "function") {
    const answer = await ask.call(DeviceOrientationEvent);
    if (answer !== "granted") {
      throw new CompassError(
        "The compass was not allowed. Allow motion and orientation access for this page " +
          "in your browser's settings, then reload.");
    }
  }
}

// Logs every heading from now on: samples [[timeStamp_ms, heading_deg], ...].
export class CompassLog {
  constructor() {
    this.samples = [];
    this.source = null;
    this.listeners = new Set();
    this.onAbsolute = (event) => this.#take(event, "deviceorientationabsolute");
    this.onRelative = (event) => {
      // iOS: deviceorientation carries webkitCompassHeading (already the rear camera's
      // heading, from true or magnetic north); elsewhere a plain deviceorientation is
      // relative to an arbitrary start and of no use.
      if (typeof event.webkitCompassHeading === "number") this.#take(event, "webkitCompassHeading");
    };
  }

  start() {
    window.addEventListener("deviceorientationabsolute", this.onAbsolute);
    window.addEventListener("deviceorientation", this.onRelative);
  }

  stop() {
    window.removeEventListener("deviceorientationabsolute", this.onAbsolute);
    window.removeEventListener("deviceorientation", this.onRelative);
  }

  // Resolves when the first heading arrives; fails after `ms` with a message for a visitor.
  firstHeading(ms = 2500) {
    if (this.samples.length) return Promise.resolve();
    return new Promise((resolve, reject) => {
      const timer = setTimeout(() => {
        this.listeners.delete(done);
        reject(new CompassError(
          "This device gives no compass heading. SweepLoc needs a phone with a compass " +
            "(a laptop or desktop has none)."));
      }, ms);
      const done = () => { clearTimeout(timer); this.listeners.delete(done); resolve(); };
      this.listeners.add(done);
    });
  }

  onHeading(listener) { this.listeners.add(listener); }

  #take(event, source) {
    let heading;
    if (source === "webkitCompassHeading") heading = event.webkitCompassHeading;
    else if (event.absolute === false || event.alpha === null) return;
    else heading = rearCameraHeading(event.alpha, event.beta ?? 90, event.gamma ?? 0);
    if (heading === null || !Number.isFinite(heading)) return;
    if (this.source !== null && this.source !== source) return; // one sensor per log
    this.source = source;
    this.samples.push([event.timeStamp, heading]);
    if (this.samples.length > MAX_SAMPLES) this.samples.splice(0, this.samples.length - MAX_SAMPLES / 2);
    for (const listener of [...this.listeners]) listener(heading);
  }
}
