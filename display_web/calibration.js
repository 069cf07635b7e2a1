// Physical pixel size of this screen: ?ppmm= in the URL, or an on-screen
// calibration against a bank card (ISO/IEC 7810 ID-1, 85.60 x 53.98 mm)
// remembered in localStorage. The value is device pixels per millimetre,
// what the station's ScreenGeometry.px_per_mm means.

export const CARD_WIDTH_MM = 85.6;
export const CARD_HEIGHT_MM = 53.98;
export const STORAGE_KEY = "dynmarker.px_per_mm";
const MIN_PPMM = 0.5;
const MAX_PPMM = 100.0;

/** A px_per_mm the station accepts (ScreenGeometry: 0.5 <= ppmm <= 100), else null. */
export function validPpmm(value) {
  // Number(), not parseFloat(): "10abc" is a typo, not 10.
  const v = typeof value === "number" ? value : value ? Number(value) : NaN;
  return Number.isFinite(v) && v >= MIN_PPMM && v <= MAX_PPMM ? v : null;
}

/**
 * Where the pixel size comes from, in order: ?ppmm=, the stored calibration,
 * else a guess from CSS's 96 px per inch (usually wrong on phones and tablets).
 * Returns {ppmm, source: "url" | "calibrated" | "guess"}.
 */
export function currentPpmm(search, storage, devicePixelRatio) {
  const fromUrl = validPpmm(new URLSearchParams(search).get("ppmm"));
  if (fromUrl !== null) return { ppmm: fromUrl, source: "url" };
  let stored = null;
  try {
    stored = validPpmm(storage.getItem(STORAGE_KEY));
  } catch {
    stored = null; // storage disabled (private mode): fall through to the guess
  }
  if (stored !== null) return { ppmm: stored, source: "calibrated" };
  return { ppmm: (96 / 25.4) * devicePixelRatio, source: "guess" };
}

/**
 * Show the card overlay: the user drags the corner handle (or uses the
 * buttons) until the outline matches a real card held against the screen.
 * Resolves with the new ppmm after "Save" (stored), or null on "Cancel".
 */
export function calibrate(doc, storage, { initialPpmm, devicePixelRatio }) {
  return new Promise((resolve) => {
    const dpr = devicePixelRatio;
    // The card's width in CSS px; the outline is drawn in CSS px, ppmm is in device px.
    let widthCss = (initialPpmm * CARD_WIDTH_MM) / dpr;
    const root = doc.createElement("div");
    root.id = "calibration";
    root.innerHTML = `
      <p class="cal-text">Hold a bank card (ID-1, 85.60 × 53.98 mm) against the screen,
        top-left corner on the mark, and drag the round handle until the outline matches it.</p>
      <div id="cal-card"><div id="cal-handle" title="drag"></div></div>
      <div class="cal-buttons">
        <button id="cal-smaller" type="button">−</button>
        <button id="cal-bigger" type="button">+</button>
        <span id="cal-value"></span>
        <button id="cal-save" type="button">Save</button>
        <button id="cal-cancel" type="button">Cancel</button>
      </div>`;
    doc.body.appendChild(root);
    const card = root.querySelector("#cal-card");
    const handle = root.querySelector("#cal-handle");
    const value = root.querySelector("#cal-value");
    const ppmmNow = () => (widthCss * dpr) / CARD_WIDTH_MM;
    const layout = () => {
      widthCss = Math.max(40, widthCss);
      card.style.width = `${widthCss}px`;
      card.style.height = `${(widthCss * CARD_HEIGHT_MM) / CARD_WIDTH_MM}px`;
      value.textContent = `${ppmmNow().toFixed(3)} px/mm`;
    };
    layout();
    let drag = null;
    handle.addEventListener("pointerdown", (ev) => {
      ev.preventDefault();
      ev.stopPropagation();
      handle.setPointerCapture?.(ev.pointerId);
      drag = { x0: ev.clientX, y0: ev.clientY, w0: widthCss };
    });
    handle.addEventListener("pointermove", (ev) => {
      if (drag === null) return;
      // Follow the pointer along the card's diagonal so width and height both track.
      const dx = ev.clientX - drag.x0;
      const dy = (ev.clientY - drag.y0) * (CARD_WIDTH_MM / CARD_HEIGHT_MM);
      widthCss = drag.w0 + (Math.abs(dx) >= Math.abs(dy) ? dx : dy);
      layout();
    });
    const endDrag = () => {
      drag = null;
    };
    handle.addEventListener("pointerup", endDrag);
    handle.addEventListener("pointercancel", endDrag);
    root.querySelector("#cal-smaller").addEventListener("click", () => {
      widthCss -= 1 / dpr; // one device pixel
      layout();
    });
    root.querySelector("#cal-bigger").addEventListener("click", () => {
      widthCss += 1 / dpr;
      layout();
    });
    const done = (result) => {
      root.remove();
      resolve(result);
    };
    root.querySelector("#cal-save").addEventListener("click", () => {
      const ppmm = validPpmm(ppmmNow());
      if (ppmm === null) {
        value.textContent = `${ppmmNow().toFixed(3)} px/mm is out of range (0.5..100)`;
        return;
      }
      try {
        storage.setItem(STORAGE_KEY, String(ppmm));
      } catch {
        // storage disabled: the value still holds for this page's life
      }
      done(ppmm);
    });
    root.querySelector("#cal-cancel").addEventListener("click", () => done(null));
    root.addEventListener("click", (ev) => ev.stopPropagation()); // not a fullscreen tap
  });
}
