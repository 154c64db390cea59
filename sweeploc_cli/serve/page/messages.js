// What a visitor reads when a sweep did not give a position: the reason in plain words and
// what to try. The server's own reason (for the venue's staff) stays in the details.

const ADVICE = [
  [/no landmark was recognised|fewer than \d+ usable landmarks/,
    "Not enough shop signs were seen.",
    "Sweep again more slowly, keeping the shop signs in view, and turn further around."],
  [/fewer than \d+ consistent landmarks|geometry does not determine|no two bearing lines/,
    "The signs that were seen do not pin down one place.",
    "Step away from the wall or the corner, then sweep all the way around."],
  [/does not cover|compass/i,
    "The compass readings did not match the video.",
    "Hold the phone upright, keep the page open during the sweep, and try again."],
  [/is .* long; a sweep needs|clip is .* long/,
    "The sweep was too short or too long.",
    "Sweep for 6 to 8 seconds: the button stops by itself."],
];

export function explainFailure(reason) {
  const text = String(reason || "");
  for (const [pattern, what, tryThis] of ADVICE) {
    if (pattern.test(text)) return { what, tryThis, detail: text };
  }
  return {
    what: "Your position could not be found from this sweep.",
    tryThis: "Sweep again slowly, turning all the way around.",
    detail: text,
  };
}

// An HTTP error from the server (its JSON error) in words for a visitor.
export function explainError(status, error) {
  const message = error?.message || `HTTP ${status}`;
  if (status === 429) return { what: "The server is busy.", tryThis: "Try again in a few seconds.", detail: message };
  if (status === 413) return { what: "The recording is too large to send.", tryThis: "Sweep for 6 to 8 seconds only.", detail: message };
  if (status === 422 || status === 400) return { ...explainFailure(message), detail: message };
  return { what: "Something went wrong on the server.", tryThis: "Try again in a moment.", detail: message };
}
