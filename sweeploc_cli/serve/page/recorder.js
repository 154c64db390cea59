// The camera and the recording: the rear camera's live view, a MediaRecorder clip of the
// sweep, and where the clip's time 0 lies on the performance.now() clock (see timing.js).

export class CameraError extends Error {}

// Open the rear camera (facingMode environment) and show it in `video`.
export async function openCamera(video) {
  if (!navigator.mediaDevices?.getUserMedia) {
    throw new CameraError(
      "This browser cannot use the camera here. Open the page over HTTPS (or on this " +
        "device's localhost) in Chrome, Safari or Firefox.");
  }
  let stream;
  try {
    stream = await navigator.mediaDevices.getUserMedia({
      audio: false,
      // 4:3, the sensor's own shape: a 16:9 stream is a crop that narrows the field of view
      // across a portrait frame (its short side) to about 0.75 of the full sensor's.
      video: {
        facingMode: { ideal: "environment" },
        width: { ideal: 1280 },
        height: { ideal: 960 },
        frameRate: { ideal: 30 },
      },
    });
  } catch (error) {
    const refused = error?.name === "NotAllowedError" || error?.name === "SecurityError";
    throw new CameraError(refused
      ? "The camera was not allowed. Allow camera access for this page in your browser's " +
        "settings, then reload."
      : `The camera could not be opened (${error?.name || error}).`);
  }
  video.srcObject = stream;
  await video.play().catch(() => {});
  return stream;
}

// The first type this browser records: Chrome and Firefox record WebM, Safari MP4.
export function recordingType() {
  const types = [
    "video/webm;codecs=vp8",
    "video/webm;codecs=vp9",
    "video/webm",
    "video/mp4;codecs=avc1",
    "video/mp4",
  ];
  return types.find((type) => globalThis.MediaRecorder?.isTypeSupported?.(type)) || "";
}

// One recording of `stream`; `start()` then `stop()` resolves {blob, type, timing, stoppedAt}.
// `clock` (timing.js's FrameClock on the live view) places the clip's time 0.
export class SweepRecorder {
  constructor(stream, clock) {
    if (!globalThis.MediaRecorder) {
      throw new CameraError("This browser cannot record video (no MediaRecorder).");
    }
    this.type = recordingType();
    this.recorder = new MediaRecorder(stream, {
      ...(this.type ? { mimeType: this.type } : {}),
      videoBitsPerSecond: 4_000_000, // 4 MB for 8 s; 8 Mbps localized no better in the browser test
    });
    this.chunks = [];
    this.clock = clock;
    this.recorder.addEventListener("dataavailable", (event) => {
      if (event.data?.size) this.chunks.push(event.data);
    });
  }

  async start() {
    await this.clock.nextFrame();
    const started = new Promise((resolve) =>
      this.recorder.addEventListener("start", resolve, { once: true }));
    this.startCalledAt = performance.now();
    this.recorder.start();
    await started;
  }

  async stop() {
    const stopped = new Promise((resolve) =>
      this.recorder.addEventListener("stop", resolve, { once: true }));
    this.recorder.stop();
    const stoppedAt = performance.now();
    await stopped;
    const type = this.recorder.mimeType || this.type || "video/webm";
    return {
      blob: new Blob(this.chunks, { type }),
      type,
      stoppedAt,
      timing: { ...this.clock.videoStart(this.startCalledAt), start_call_ms: this.startCalledAt },
    };
  }
}
