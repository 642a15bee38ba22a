// Texture pixels <-> points on the mesh, through the texture coordinates (the page's side
// of morphable.landmarks.texture_to_mesh, "barycentric"): a texture landmark lies on the
// surface at the point with its barycentric weights in the UV triangle that holds it. One
// inside no UV triangle snaps onto the closest point of the nearest one when that is
// within SNAP_PX texture pixels and SNAP_MM on the surface (the server's rule and
// tolerances, texture_to_mesh.SNAP_TOLERANCE_PX / _MM); farther off it is off the surface.
// Pixel convention of morphable.geometry.conventions: x right, y down, pixel centres at
// integers: x = u w - 0.5, y = (1 - v) h - 0.5.

const CELL = 8; // texture pixels per side of a lookup cell
const INSIDE_EPS = 1e-9; // as texture_to_mesh._INSIDE_EPS
export const SNAP_PX = 3.0; // as texture_to_mesh.SNAP_TOLERANCE_PX
export const SNAP_MM = 1.5; // as texture_to_mesh.SNAP_TOLERANCE_MM

/** [w0, w1, w2, distance]: the closest point of triangle (a, b, c) to p, on an edge. */
function closestOnEdges(x, y, t) {
  let best = null;
  for (const [i, j] of [[0, 1], [1, 2], [2, 0]]) {
    const ux = t[2 * i], uy = t[2 * i + 1], ex = t[2 * j] - ux, ey = t[2 * j + 1] - uy;
    const length2 = ex * ex + ey * ey;
    const s = length2 > 0 ? Math.max(0, Math.min(1, ((x - ux) * ex + (y - uy) * ey) / length2)) : 0;
    const d = Math.hypot(x - (ux + s * ex), y - (uy + s * ey));
    if (best === null || d < best[3]) {
      const w = [0, 0, 0];
      w[i] = 1 - s;
      w[j] = s;
      best = [...w, d];
    }
  }
  return best;
}

export class UvMap {
  /**
   * positions (n*3), triangles (m*3), and uv (n*2, per vertex) or cornerUv (m*3*2);
   * width, height: the texture image's size in pixels.
   */
  constructor({ positions, triangles, uv = null, cornerUv = null, width, height }) {
    const m = triangles.length / 3;
    const px = new Float64Array(m * 6); // corner pixels: x0 y0 x1 y1 x2 y2 per triangle
    for (let t = 0; t < m; t++) {
      for (let k = 0; k < 3; k++) {
        const [u, v] = cornerUv ? [cornerUv[6 * t + 2 * k], cornerUv[6 * t + 2 * k + 1]]
          : [uv[2 * triangles[3 * t + k]], uv[2 * triangles[3 * t + k] + 1]];
        px[6 * t + 2 * k] = u * width - 0.5;
        px[6 * t + 2 * k + 1] = (1 - v) * height - 0.5;
      }
    }
    // orientation of each UV triangle; the layout's dominant one (the more triangles,
    // as texture_to_mesh counts them) wins an overlap
    const sign = new Int8Array(m);
    let total = 0;
    for (let t = 0; t < m; t++) {
      const o = 6 * t;
      const area = (px[o + 2] - px[o]) * (px[o + 5] - px[o + 1]) - (px[o + 4] - px[o]) * (px[o + 3] - px[o + 1]);
      sign[t] = Math.sign(area);
      total += sign[t];
    }
    this.dominant = Math.sign(total) || 1;
    this.cols = Math.ceil(width / CELL) + 1;
    this.rows = Math.ceil(height / CELL) + 1;
    const cells = Array.from({ length: this.cols * this.rows }, () => []);
    for (let t = 0; t < m; t++) {
      const o = 6 * t;
      const xs = [px[o], px[o + 2], px[o + 4]], ys = [px[o + 1], px[o + 3], px[o + 5]];
      if (![...xs, ...ys].every(Number.isFinite)) continue;
      const c0 = this._col(Math.min(...xs)), c1 = this._col(Math.max(...xs));
      const r0 = this._row(Math.min(...ys)), r1 = this._row(Math.max(...ys));
      for (let r = r0; r <= r1; r++) for (let c = c0; c <= c1; c++) cells[r * this.cols + c].push(t);
    }
    Object.assign(this, { positions, triangles, px, sign, cells, width, height });
  }

  _col(x) { return Math.max(0, Math.min(this.cols - 1, Math.floor((x + 0.5) / CELL))); }
  _row(y) { return Math.max(0, Math.min(this.rows - 1, Math.floor((y + 0.5) / CELL))); }

  /** {triangle, weights} of the UV triangle holding texture pixel (x, y), or null. */
  locate(x, y) {
    const px = this.px;
    let best = null;
    for (const t of this.cells[this._row(y) * this.cols + this._col(x)]) {
      const o = 6 * t;
      const x0 = px[o], y0 = px[o + 1];
      const ax = px[o + 2] - x0, ay = px[o + 3] - y0, bx = px[o + 4] - x0, by = px[o + 5] - y0;
      const det = ax * by - bx * ay;
      if (!det) continue;
      const w1 = ((x - x0) * by - bx * (y - y0)) / det;
      const w2 = (ax * (y - y0) - (x - x0) * ay) / det;
      const w0 = 1 - w1 - w2;
      if (w0 < -INSIDE_EPS || w1 < -INSIDE_EPS || w2 < -INSIDE_EPS) continue;
      const rank = this.sign[t] === this.dominant ? 0 : 1; // then the lower index (t ascends)
      if (best === null || rank < best.rank) best = { triangle: t, weights: [w0, w1, w2], rank };
    }
    return best;
  }

  /** {triangle, weights, distance} of the closest point of the nearest UV triangle to a
   * pixel inside none, searched within SNAP_PX; null when none is that near. */
  nearest(x, y) {
    const px = this.px;
    const reach = Math.ceil(SNAP_PX / CELL);
    const c = this._col(x), r = this._row(y);
    let best = null;
    const seen = new Set();
    for (let rr = Math.max(0, r - reach); rr <= Math.min(this.rows - 1, r + reach); rr++) {
      for (let cc = Math.max(0, c - reach); cc <= Math.min(this.cols - 1, c + reach); cc++) {
        for (const t of this.cells[rr * this.cols + cc]) {
          if (seen.has(t)) continue;
          seen.add(t);
          const [w0, w1, w2, d] = closestOnEdges(x, y, px.subarray(6 * t, 6 * t + 6));
          if (d <= SNAP_PX && (best === null || d < best.distance)) {
            best = { triangle: t, weights: [w0, w1, w2], distance: d };
          }
        }
      }
    }
    return best;
  }

  /** Length (mm) on the surface of the texture step from a triangle's point to pixel
   * (x, y), through the triangle's own texture-to-surface map (Infinity if degenerate). */
  stepMm(triangle, weights, x, y) {
    const o = 6 * triangle, px = this.px, p = this.positions, tri = this.triangles;
    const ax = px[o + 2] - px[o], ay = px[o + 3] - px[o + 1];
    const bx = px[o + 4] - px[o], by = px[o + 5] - px[o + 1];
    const det = ax * by - bx * ay;
    if (Math.abs(det) < 1e-12) return Infinity;
    const [qx, qy] = [0, 1].map((k) => weights.reduce((sum, w, j) => sum + w * px[o + 2 * j + k], 0));
    const dx = x - qx, dy = y - qy;
    const s = (dx * by - bx * dy) / det, u = (ax * dy - dx * ay) / det; // edge coordinates
    const corner = (k, axis) => p[3 * tri[3 * triangle + k] + axis];
    let length2 = 0;
    for (let axis = 0; axis < 3; axis++) {
      const step = s * (corner(1, axis) - corner(0, axis)) + u * (corner(2, axis) - corner(0, axis));
      length2 += step * step;
    }
    return Math.sqrt(length2);
  }

  /** Mesh point (mm) of a texture pixel, snapped onto the surface just off it, or null
   * off the surface. */
  toMesh(x, y) {
    let hit = this.locate(x, y);
    if (!hit) {
      hit = this.nearest(x, y);
      if (!hit || this.stepMm(hit.triangle, hit.weights, x, y) > SNAP_MM) return null;
    }
    const p = this.positions, tri = this.triangles, t = hit.triangle;
    return [0, 1, 2].map((axis) => hit.weights.reduce(
      (sum, w, k) => sum + w * p[3 * tri[3 * t + k] + axis], 0));
  }

  /** Texture pixel [x, y] of a surface point given as triangle and barycentric weights. */
  toPixel(triangle, weights) {
    const o = 6 * triangle;
    const x = weights[0] * this.px[o] + weights[1] * this.px[o + 2] + weights[2] * this.px[o + 4];
    const y = weights[0] * this.px[o + 1] + weights[1] * this.px[o + 3] + weights[2] * this.px[o + 5];
    return [Math.max(-0.5, Math.min(this.width - 0.5, x)), Math.max(-0.5, Math.min(this.height - 0.5, y))];
  }
}
