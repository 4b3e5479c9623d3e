// The photo canvas and its region tools: a four-corner quad, a dragged box, or a painted mask. Coordinates are kept
// in image pixels (what the API takes); the canvas shows the photo scaled to fit. One region kind at a time: using
// another tool replaces the region.

const ACCENT = "rgb(224, 168, 115)";
const HANDLE_PX = 14; // pick radius of a quad corner, in CSS pixels
const CORNER_LABELS = ["TL", "TR", "BR", "BL"]; // the order the API takes them in

/** Four points in any order -> top-left, top-right, bottom-right, bottom-left (clockwise on screen, y down). */
export function orderCorners(points) {
  const cx = points.reduce((s, p) => s + p[0], 0) / points.length;
  const cy = points.reduce((s, p) => s + p[1], 0) / points.length;
  const byAngle = [...points].sort((a, b) => Math.atan2(a[1] - cy, a[0] - cx) - Math.atan2(b[1] - cy, b[0] - cx));
  let first = 0;
  byAngle.forEach((p, i) => {
    if (p[0] + p[1] < byAngle[first][0] + byAngle[first][1]) first = i;
  });
  return [...byAngle.slice(first), ...byAngle.slice(0, first)];
}

const fmt = (v) => String(Math.round(v * 10) / 10);

export class RegionEditor {
  /**
   * @param {HTMLCanvasElement} canvas the visible canvas (focusable)
   * @param {HTMLElement} container the element whose width the canvas fills
   * @param {() => void} onChange told whenever the region changes
   */
  constructor(canvas, container, onChange) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.container = container;
    this.onChange = onChange;
    this.photo = null; // HTMLImageElement, drawn scaled
    this.width = 0; // image pixels
    this.height = 0;
    this.tool = "quad";
    this.brushSize = 32; // diameter in CSS pixels, so it feels the same at any zoom
    this.erase = false;
    this.mask = document.createElement("canvas"); // image-sized; painted pixels are opaque
    this.clear(false);
    this.hover = null; // [x, y] in image pixels, for the brush outline
    this.cursor = null; // keyboard cursor in image pixels (shown while the canvas has keyboard focus)
    this.drag = null; // the pointer gesture in progress
    this.frame = 0;

    canvas.addEventListener("pointerdown", (e) => this.pointerDown(e));
    canvas.addEventListener("pointermove", (e) => this.pointerMove(e));
    canvas.addEventListener("pointerup", (e) => this.pointerUp(e));
    canvas.addEventListener("pointercancel", (e) => this.pointerUp(e));
    canvas.addEventListener("pointerleave", () => {
      this.hover = null;
      this.draw();
    });
    canvas.addEventListener("keydown", (e) => this.keyDown(e));
    canvas.addEventListener("focus", () => {
      if (canvas.matches(":focus-visible")) this.cursor ??= [this.width / 2, this.height / 2];
      this.draw();
    });
    canvas.addEventListener("blur", () => {
      this.cursor = null;
      this.draw();
    });
    new ResizeObserver(() => this.layout()).observe(container);
  }

  /** Show a decoded photo; the region is cleared. */
  setPhoto(image) {
    this.photo = image;
    this.width = image.naturalWidth;
    this.height = image.naturalHeight;
    this.mask.width = this.width;
    this.mask.height = this.height;
    this.canvas.hidden = false;
    this.clear(false);
    this.layout();
    this.onChange();
  }

  removePhoto() {
    this.photo = null;
    this.width = this.height = 0;
    this.canvas.hidden = true;
    this.clear(false);
    this.onChange();
  }

  setTool(tool) {
    this.tool = tool;
    this.drag = null;
    this.draw();
  }

  /** Forget the region (the whole photo is then the material). */
  clear(notify = true) {
    this.kind = null; // null | "quad" | "box" | "mask"
    this.quad = []; // up to four [x, y], in click order
    this.box = null; // {x0, y0, x1, y1}
    this.boxAnchor = null; // first corner of a keyboard-made box
    this.mask.getContext("2d").clearRect(0, 0, this.mask.width, this.mask.height);
    if (notify) {
      this.draw();
      this.onChange();
    }
  }

  /** Fit the canvas to its container (and the window's height), keeping the photo's aspect ratio. */
  layout() {
    if (!this.photo) return;
    const style = getComputedStyle(this.container);
    const availWidth = this.container.clientWidth - parseFloat(style.paddingLeft) - parseFloat(style.paddingRight);
    const availHeight = Math.max(240, window.innerHeight * 0.65);
    const scale = Math.min(availWidth / this.width, availHeight / this.height);
    const cssWidth = Math.max(1, Math.floor(this.width * scale));
    const cssHeight = Math.max(1, Math.floor(this.height * scale));
    const dpr = window.devicePixelRatio || 1;
    this.canvas.style.width = `${cssWidth}px`;
    this.canvas.style.height = `${cssHeight}px`;
    this.canvas.width = Math.round(cssWidth * dpr);
    this.canvas.height = Math.round(cssHeight * dpr);
    this.draw();
  }

  /** Image pixels per CSS pixel of the canvas. */
  imagePerCss() {
    return this.width / this.canvas.getBoundingClientRect().width;
  }

  toImage(event) {
    const rect = this.canvas.getBoundingClientRect();
    const x = ((event.clientX - rect.left) / rect.width) * this.width;
    const y = ((event.clientY - rect.top) / rect.height) * this.height;
    return [Math.min(Math.max(x, 0), this.width), Math.min(Math.max(y, 0), this.height)];
  }

  /** Start a region of `kind`, dropping a region of another kind. */
  claim(kind) {
    if (this.kind === kind) return;
    this.clear(false);
    this.kind = kind;
  }

  // --- pointer gestures ------------------------------------------------------------------------------------------

  pointerDown(event) {
    if (!this.photo || event.button > 0) return;
    event.preventDefault();
    this.canvas.focus({ preventScroll: true });
    this.canvas.setPointerCapture(event.pointerId);
    const p = this.toImage(event);
    if (this.tool === "quad") {
      const near = this.nearestCorner(p);
      if (near >= 0) {
        this.drag = { kind: "corner", index: near };
      } else {
        this.addQuadPoint(p);
        this.drag = { kind: "corner", index: this.quad.length - 1 };
      }
    } else if (this.tool === "box") {
      this.claim("box");
      this.drag = { kind: "box", anchor: p };
      this.box = { x0: p[0], y0: p[1], x1: p[0], y1: p[1] };
    } else {
      this.claim("mask");
      this.drag = { kind: "brush", last: p };
      this.paint(p, p);
    }
    this.draw();
  }

  pointerMove(event) {
    if (!this.photo) return;
    const p = this.toImage(event);
    this.hover = p;
    const drag = this.drag;
    if (drag?.kind === "corner") {
      this.quad[drag.index] = p;
    } else if (drag?.kind === "box") {
      this.box = boxFrom(drag.anchor, p);
    } else if (drag?.kind === "brush") {
      this.paint(drag.last, p);
      drag.last = p;
    }
    this.draw();
  }

  pointerUp(event) {
    const drag = this.drag;
    if (!drag) return;
    this.drag = null;
    if (this.canvas.hasPointerCapture(event.pointerId)) this.canvas.releasePointerCapture(event.pointerId);
    if (drag.kind === "box") this.finishBox();
    this.draw();
    this.onChange();
  }

  nearestCorner(p) {
    if (this.kind !== "quad") return -1;
    const radius = HANDLE_PX * this.imagePerCss();
    let best = -1;
    let bestDist = radius;
    this.quad.forEach((q, i) => {
      const d = Math.hypot(q[0] - p[0], q[1] - p[1]);
      if (d <= bestDist) {
        best = i;
        bestDist = d;
      }
    });
    return best;
  }

  addQuadPoint(p) {
    this.claim("quad");
    if (this.quad.length >= 4) this.quad = []; // a fifth click starts a new quad
    this.quad.push(p);
  }

  finishBox() {
    const b = this.box;
    if (!b || b.x1 - b.x0 < 2 || b.y1 - b.y0 < 2) {
      this.box = null;
      this.kind = null;
    }
  }

  /** Paint (or erase) a round-capped stroke from a to b into the mask, in image pixels. */
  paint(a, b) {
    const ctx = this.mask.getContext("2d");
    ctx.save();
    ctx.globalCompositeOperation = this.erase ? "destination-out" : "source-over";
    ctx.strokeStyle = ctx.fillStyle = ACCENT;
    ctx.lineWidth = this.brushSize * this.imagePerCss();
    ctx.lineCap = ctx.lineJoin = "round";
    ctx.beginPath();
    ctx.moveTo(a[0], a[1]);
    ctx.lineTo(b[0] + 0.01, b[1]); // a zero-length segment draws nothing; nudge it so a click leaves a dab
    ctx.stroke();
    ctx.restore();
  }

  // --- keyboard: a cursor moved with the arrows, Enter or Space acts at it --------------------------------------

  keyDown(event) {
    if (!this.photo) return;
    const step = (event.shiftKey ? 0.1 : 0.01) * Math.max(this.width, this.height);
    const moves = { ArrowLeft: [-step, 0], ArrowRight: [step, 0], ArrowUp: [0, -step], ArrowDown: [0, step] };
    this.cursor ??= [this.width / 2, this.height / 2];
    if (event.key in moves) {
      const [dx, dy] = moves[event.key];
      this.cursor = [
        Math.min(Math.max(this.cursor[0] + dx, 0), this.width),
        Math.min(Math.max(this.cursor[1] + dy, 0), this.height),
      ];
      if (this.boxAnchor) this.box = boxFrom(this.boxAnchor, this.cursor);
    } else if (event.key === "Enter" || event.key === " ") {
      this.actAtCursor();
      this.onChange();
    } else if (event.key === "Escape" || event.key === "Backspace" || event.key === "Delete") {
      if (this.boxAnchor) {
        this.boxAnchor = null;
        this.box = null;
        this.kind = null;
      } else if (this.kind === "quad") {
        this.quad.pop();
        if (!this.quad.length) this.kind = null;
      } else {
        return; // leave Escape to the page
      }
      this.onChange();
    } else {
      return;
    }
    event.preventDefault();
    this.draw();
  }

  actAtCursor() {
    const p = [...this.cursor];
    if (this.tool === "quad") {
      this.addQuadPoint(p);
    } else if (this.tool === "box") {
      if (!this.boxAnchor) {
        this.claim("box");
        this.boxAnchor = p;
        this.box = boxFrom(p, p);
      } else {
        this.box = boxFrom(this.boxAnchor, p);
        this.boxAnchor = null;
        this.finishBox();
      }
    } else {
      this.claim("mask");
      this.paint(p, p);
    }
  }

  // --- what the API gets -----------------------------------------------------------------------------------------

  /**
   * The region as the API takes it: {kind: "none"} | {kind: "quad", quad: "x1,y1,...", count} |
   * {kind: "box", box: "x0,y0,x1,y1"} | {kind: "mask"} (call maskBlob for the file).
   */
  region() {
    if (this.kind === "quad") {
      if (this.quad.length < 4) return { kind: "quad", count: this.quad.length, quad: null };
      const corners = orderCorners(this.quad);
      return { kind: "quad", count: 4, quad: corners.flat().map(fmt).join(","), corners };
    }
    if (this.kind === "box" && this.box && !this.boxAnchor) {
      const b = this.box;
      const box = [Math.floor(b.x0), Math.floor(b.y0), Math.ceil(b.x1), Math.ceil(b.y1)];
      return { kind: "box", box: box.join(",") };
    }
    if (this.kind === "mask") return { kind: "mask" };
    return { kind: "none" };
  }

  /** The painted mask as the API wants it: a PNG of the image's size, 255 = material, 0 = not. */
  maskBlob() {
    const { width, height } = this.mask;
    const painted = this.mask.getContext("2d").getImageData(0, 0, width, height);
    const out = new ImageData(width, height);
    for (let i = 0; i < painted.data.length; i += 4) {
      const v = painted.data[i + 3] > 127 ? 255 : 0; // threshold the soft brush edge
      out.data[i] = out.data[i + 1] = out.data[i + 2] = v;
      out.data[i + 3] = 255;
    }
    const canvas = document.createElement("canvas");
    canvas.width = width;
    canvas.height = height;
    canvas.getContext("2d").putImageData(out, 0, 0);
    return new Promise((resolve) => canvas.toBlob(resolve, "image/png"));
  }

  summary() {
    if (!this.photo) return "No photo yet";
    const r = this.region();
    if (r.kind === "quad" && !r.quad) {
      return `Quad: ${r.count} of 4 corners; next: click a corner`;
    }
    if (r.kind === "quad") return `quad ${r.quad}`;
    if (r.kind === "box") return `box ${r.box}`;
    if (r.kind === "mask") return "mask painted";
    if (this.boxAnchor) return "Box: move the cursor to the opposite corner and press Enter";
    return `Whole photo (${this.width} × ${this.height})`;
  }

  // --- drawing ---------------------------------------------------------------------------------------------------

  draw() {
    if (this.frame) return;
    this.frame = requestAnimationFrame(() => {
      this.frame = 0;
      this.render();
    });
  }

  render() {
    const { ctx, canvas } = this;
    if (!this.photo) return;
    const sx = canvas.width / this.width; // backing pixels per image pixel
    const css = canvas.width / canvas.getBoundingClientRect().width || 1; // backing pixels per CSS pixel
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    ctx.drawImage(this.photo, 0, 0, canvas.width, canvas.height);
    ctx.setTransform(sx, 0, 0, sx, 0, 0); // from here on, draw in image pixels
    const line = (1.5 * css) / sx;

    if (this.kind === "mask") {
      ctx.globalAlpha = 0.55;
      ctx.drawImage(this.mask, 0, 0);
      ctx.globalAlpha = 1;
    }
    if (this.kind === "quad" && this.quad.length) this.renderQuad(line);
    if (this.kind === "box" && this.box) this.renderBox(line);
    if (this.tool === "brush" && (this.hover || this.cursor)) {
      const p = this.hover || this.cursor;
      ctx.beginPath();
      ctx.arc(p[0], p[1], (this.brushSize * this.imagePerCss()) / 2, 0, 2 * Math.PI);
      ctx.strokeStyle = this.erase ? "#ff8a80" : "#fff";
      ctx.lineWidth = line;
      ctx.stroke();
    }
    if (this.cursor) this.renderCursor(line);
  }

  /** Darken everything outside the polygon, so the chosen material stands out. */
  dimOutside(points) {
    const ctx = this.ctx;
    ctx.beginPath();
    ctx.rect(0, 0, this.width, this.height);
    points.forEach((p, i) => (i ? ctx.lineTo(p[0], p[1]) : ctx.moveTo(p[0], p[1])));
    ctx.closePath();
    ctx.fillStyle = "rgba(0, 0, 0, 0.45)";
    ctx.fill("evenodd");
  }

  renderQuad(line) {
    const ctx = this.ctx;
    const done = this.quad.length === 4;
    const points = done ? orderCorners(this.quad) : this.quad;
    if (done) this.dimOutside(points);
    ctx.beginPath();
    points.forEach((p, i) => (i ? ctx.lineTo(p[0], p[1]) : ctx.moveTo(p[0], p[1])));
    if (done) ctx.closePath();
    ctx.strokeStyle = ACCENT;
    ctx.lineWidth = line * 1.5;
    ctx.stroke();
    const r = line * 5;
    ctx.font = `${line * 9}px system-ui, sans-serif`;
    points.forEach((p, i) => {
      ctx.beginPath();
      ctx.arc(p[0], p[1], r, 0, 2 * Math.PI);
      ctx.fillStyle = ACCENT;
      ctx.fill();
      ctx.strokeStyle = "#111";
      ctx.lineWidth = line;
      ctx.stroke();
      ctx.fillStyle = "#fff";
      ctx.fillText(done ? CORNER_LABELS[i] : String(i + 1), p[0] + r * 1.4, p[1] - r * 1.4);
    });
  }

  renderBox(line) {
    const { x0, y0, x1, y1 } = this.box;
    const corners = [[x0, y0], [x1, y0], [x1, y1], [x0, y1]];
    this.dimOutside(corners);
    this.ctx.strokeStyle = ACCENT;
    this.ctx.lineWidth = line * 1.5;
    this.ctx.strokeRect(x0, y0, x1 - x0, y1 - y0);
  }

  renderCursor(line) {
    const ctx = this.ctx;
    const [x, y] = this.cursor;
    const arm = line * 10;
    ctx.beginPath();
    ctx.moveTo(x - arm, y);
    ctx.lineTo(x + arm, y);
    ctx.moveTo(x, y - arm);
    ctx.lineTo(x, y + arm);
    ctx.strokeStyle = "#7cc4ff";
    ctx.lineWidth = line * 1.5;
    ctx.stroke();
  }
}

function boxFrom(a, b) {
  return { x0: Math.min(a[0], b[0]), y0: Math.min(a[1], b[1]), x1: Math.max(a[0], b[0]), y1: Math.max(a[1], b[1]) };
}
