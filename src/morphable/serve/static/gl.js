// WebGL2 mesh view of the morphable serve pages, written against the standard API
// (no dependencies). Geometry arrives as typed arrays (readArrays in common.js).
//
// Camera: orthographic, as the server's renderer (morphable.viz.render). The view
// rotation has rows r, u, f (image right, image up, towards the camera) built from yaw
// and pitch exactly as view_rotation builds them from the direction
// f = (sin yaw cos pitch, sin pitch, cos yaw cos pitch); a mesh-frame point p is drawn
// at view coordinates v = R (p - target), mm; the view shows |v.x| <= hx, |v.y| <= hy
// with hx = hy = radius * MARGIN / zoom on a square canvas.
//   mesh frame (mm) -> view frame (mm, R(p - target)) -> clip (v.x / hx, v.y / hy, -v.z / depth)
// Faces are lit from the camera on both sides (a back face gets the flipped normal).

const MARGIN = 1.05; // the server's framing leaves a margin about this size
const PITCH_LIMIT = 85; // degrees, as morphable.serve.scene.MAX_PITCH
const ZOOM_RANGE = [0.25, 40];
const LANDMARK_LIFT = 0.02; // of the framing radius towards the camera, as scene.DEPTH_TOLERANCE
const BACKGROUND = [38 / 255, 40 / 255, 46 / 255];

const SURFACE_VS = `#version 300 es
in vec3 aPos; in vec3 aNormal; in vec3 aColour; in vec2 aUv;
uniform mat4 uView; uniform vec3 uScale;
out vec3 vNormal; out vec3 vColour; out vec2 vUv;
void main() {
  vec4 v = uView * vec4(aPos, 1.0);
  gl_Position = vec4(v.x * uScale.x, v.y * uScale.y, -v.z * uScale.z, 1.0);
  vNormal = mat3(uView) * aNormal; vColour = aColour; vUv = aUv;
}`;
const SURFACE_FS = `#version 300 es
precision highp float;
in vec3 vNormal; in vec3 vColour; in vec2 vUv;
uniform int uMode; uniform sampler2D uTexture;
out vec4 outColour;
void main() {
  vec3 n = normalize(vNormal);
  if (!gl_FrontFacing) n = -n;  // two-sided: the inside of an open scan is lit too
  float diffuse = max(n.z, 0.0);  // a head light: the light comes from the camera
  float specular = pow(diffuse, 40.0) * 0.12;
  vec3 base = uMode == 2 ? texture(uTexture, vUv).rgb : uMode == 1 ? clamp(vColour, 0.0, 1.0) : vec3(0.78);
  vec3 lit = base * (0.28 + 0.72 * diffuse) + specular;
  if (!gl_FrontFacing) lit *= vec3(0.86, 0.9, 1.0);  // the back side reads as such
  outColour = vec4(lit, 1.0);
}`;
const LINE_VS = `#version 300 es
in vec3 aPos;
uniform mat4 uView; uniform vec3 uScale;
void main() {
  vec4 v = uView * vec4(aPos, 1.0);
  gl_Position = vec4(v.x * uScale.x, v.y * uScale.y, -v.z * uScale.z, 1.0);
}`;
const LINE_FS = `#version 300 es
precision highp float;
out vec4 outColour;
void main() { outColour = vec4(0.08, 0.08, 0.08, 1.0); }`;
const POINT_VS = `#version 300 es
in vec3 aPos; in vec3 aColour; in float aSize;
uniform mat4 uView; uniform vec3 uScale; uniform float uLift;
out vec3 vColour; out float vSize;
void main() {
  vec4 v = uView * vec4(aPos, 1.0);
  v.z += uLift;  // depth-tested, a little in front of the surface it lies on
  gl_Position = vec4(v.x * uScale.x, v.y * uScale.y, -v.z * uScale.z, 1.0);
  gl_PointSize = aSize; vColour = aColour; vSize = aSize;
}`;
const POINT_FS = `#version 300 es
precision highp float;
in vec3 vColour; in float vSize;
out vec4 outColour;
void main() {
  float r = length(gl_PointCoord - 0.5) * 2.0;
  if (r > 1.0) discard;
  float edge = 1.0 - 2.0 / vSize;
  outColour = vec4(r > edge ? vec3(0.0) : vColour, 1.0);
}`;

function compile(gl, vs, fs) {
  const program = gl.createProgram();
  for (const [kind, text] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
    const shader = gl.createShader(kind);
    gl.shaderSource(shader, text);
    gl.compileShader(shader);
    if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(shader));
    gl.attachShader(program, shader);
  }
  gl.linkProgram(program);
  if (!gl.getProgramParameter(program, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(program));
  const uniforms = {};
  for (let i = 0; i < gl.getProgramParameter(program, gl.ACTIVE_UNIFORMS); i++) {
    const name = gl.getActiveUniform(program, i).name;
    uniforms[name] = gl.getUniformLocation(program, name);
  }
  return { program, uniforms, attribute: (name) => gl.getAttribLocation(program, name) };
}

/** Rows r, u, f of the view rotation for yaw and pitch (degrees), as viz.render.view_rotation. */
export function viewRotation(yaw, pitch) {
  const y = (yaw * Math.PI) / 180;
  const p = (pitch * Math.PI) / 180;
  const f = [Math.sin(y) * Math.cos(p), Math.sin(p), Math.cos(y) * Math.cos(p)];
  const hint = Math.abs(f[1]) < 0.99 ? [0, 1, 0] : [0, 0, 1];
  let r = cross(hint, f);
  const n = Math.hypot(...r);
  r = r.map((c) => c / n);
  return [r, cross(f, r), f];
}

let software = null;
/** Whether WebGL is drawn in software here (SwiftShader, llvmpipe): probed once. */
export function softwareRenderer() {
  if (software === null) {
    const gl = document.createElement("canvas").getContext("webgl2");
    const info = gl && gl.getExtension("WEBGL_debug_renderer_info");
    const name = info ? String(gl.getParameter(info.UNMASKED_RENDERER_WEBGL)) : "";
    software = /swiftshader|llvmpipe|software/i.test(name);
    const lose = gl && gl.getExtension("WEBGL_lose_context");
    if (lose) lose.loseContext();
  }
  return software;
}

function cross(a, b) {
  return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
}
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];

/** Area-weighted vertex normals of an indexed triangle mesh (Float32Array n * 3). */
export function vertexNormals(positions, triangles, out) {
  const normals = out || new Float32Array(positions.length);
  normals.fill(0);
  const p = positions;
  for (let t = 0; t < triangles.length; t += 3) {
    const a = 3 * triangles[t], b = 3 * triangles[t + 1], c = 3 * triangles[t + 2];
    const ux = p[b] - p[a], uy = p[b + 1] - p[a + 1], uz = p[b + 2] - p[a + 2];
    const vx = p[c] - p[a], vy = p[c + 1] - p[a + 1], vz = p[c + 2] - p[a + 2];
    const nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
    for (const i of [a, b, c]) {
      normals[i] += nx; normals[i + 1] += ny; normals[i + 2] += nz;
    }
  }
  for (let i = 0; i < normals.length; i += 3) {
    const n = Math.hypot(normals[i], normals[i + 1], normals[i + 2]) || 1;
    normals[i] /= n; normals[i + 1] /= n; normals[i + 2] /= n;
  }
  return normals;
}

/** The unique edges of a triangle list, as pairs of corner indices of `vertexOf`. */
function uniqueEdges(triangles, nPoints, corners) {
  const seen = new Map();
  const out = [];
  for (let t = 0; t < triangles.length; t += 3) {
    for (let k = 0; k < 3; k++) {
      const a = triangles[t + k], b = triangles[t + ((k + 1) % 3)];
      const key = a < b ? a * nPoints + b : b * nPoints + a;
      if (seen.has(key)) continue;
      seen.set(key, true);
      if (corners) out.push(t + k, t + ((k + 1) % 3));
      else out.push(a, b);
    }
  }
  return new Uint32Array(out);
}

/**
 * A WebGL2 view of one mesh with orbit, pan and zoom about the pointer, wireframe and
 * depth-tested landmarks. `frames` counts the frames drawn (also `canvas.dataset.frames`).
 */
export class MeshView {
  constructor(canvas, { onCamera } = {}) {
    this.canvas = canvas;
    // multisampling is cheap on a GPU and made SwiftShader ~3x slower (docs/serve.md)
    const gl = canvas.getContext("webgl2", { antialias: !softwareRenderer(), preserveDrawingBuffer: false });
    if (!gl) throw new Error("this browser has no WebGL2: the 3D view cannot be drawn");
    this.gl = gl;
    this.surface = compile(gl, SURFACE_VS, SURFACE_FS);
    this.lines = compile(gl, LINE_VS, LINE_FS);
    this.points = compile(gl, POINT_VS, POINT_FS);
    this.buffers = {};
    this.mesh = null;
    this.options = { textured: true, wireframe: false, landmarks: true };
    this.camera = { yaw: 0, pitch: 0, zoom: 1, target: [0, 0, 0] };
    this.home = { ...this.camera };
    this.frames = 0;
    this.drawMs = 0;
    this.onCamera = onCamera || null;
    this.beforeDraw = null;
    this.landmarkData = null;
    this.pending = false;
    this.interaction = null;
    this._listen();
  }

  // -- data --------------------------------------------------------------------------
  /**
   * Show a mesh. positions (n*3 Float32, mm), triangles (m*3 Uint32); optional uv (n*2),
   * cornerUv (m*3*2: UV seams, drawn unindexed), colours (n*3 Uint8 0-255 or Float32 0-1),
   * texture (an image), centre and radius of the framing (mm).
   */
  setMesh({ positions, triangles, uv = null, cornerUv = null, colours = null, texture = null,
    centre = null, radius = null }) {
    const gl = this.gl;
    this.mesh = {
      positions, triangles, uv, cornerUv, colours, nPoints: positions.length / 3,
      expanded: cornerUv !== null, edges: null, normals: null,
    };
    if (!centre || !radius) [centre, radius] = bounds(positions);
    this.centre = centre;
    this.radius = radius;
    this.home = { yaw: this.camera.yaw, pitch: this.camera.pitch, zoom: 1, target: centre.slice() };
    this.camera.target = centre.slice();
    this.camera.zoom = 1;
    if (!this.vao) this.vao = gl.createVertexArray();
    if (this.mesh.expanded) {
      const m = triangles.length;
      this.buffers.uvData = cornerUv;
      this.count = m;
    } else {
      this.buffers.uvData = uv;
      this.count = triangles.length;
    }
    this._upload("position", this._expand(positions, 3), 3);
    this._uploadNormals();
    this._upload("colour", this._expand(colourFloats(colours, this.mesh.nPoints), 3), 3);
    this._upload("uv", this.buffers.uvData || new Float32Array(2 * (this.mesh.expanded ? triangles.length : this.mesh.nPoints)), 2);
    gl.bindVertexArray(this.vao);
    if (!this.mesh.expanded) {
      this.buffers.index = this.buffers.index || gl.createBuffer();
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, this.buffers.index);
      gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, triangles, gl.STATIC_DRAW);
    }
    gl.bindVertexArray(null);
    this.hasTexture = false;
    if (texture && (uv || cornerUv)) this.setTexture(texture);
    this.hasColours = colours !== null;
    this._edgesFor = null;
    this.requestDraw();
  }

  /** New vertex positions (same topology), e.g. a morphed model face. */
  setPositions(positions) {
    this.mesh.positions = positions;
    this._upload("position", this._expand(positions, 3), 3, true);
    this._uploadNormals(true);
    if (this.landmarkIndices) this._landmarksFromIndices();
    this.requestDraw();
  }

  /** New vertex colours, Float32 in [0, 1] (clipped when drawn). */
  setColours(colours) {
    this.mesh.colours = colours;
    this.hasColours = true;
    this._upload("colour", this._expand(colourFloats(colours, this.mesh.nPoints), 3), 3, true);
    this.requestDraw();
  }

  setTexture(image) {
    const gl = this.gl;
    this.texture = this.texture || gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, this.texture);
    gl.pixelStorei(gl.UNPACK_FLIP_Y_WEBGL, true); // v = 0 is the image's bottom row
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGB, gl.RGB, gl.UNSIGNED_BYTE, image);
    gl.pixelStorei(gl.UNPACK_FLIP_Y_WEBGL, false);
    gl.generateMipmap(gl.TEXTURE_2D);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.LINEAR_MIPMAP_LINEAR);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.LINEAR);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
    this.hasTexture = true;
    this.requestDraw();
  }

  /**
   * Landmarks: points (l*3 Float32 mm, NaN rows not drawn), colours (l*3, 0-255),
   * selected index (drawn larger) or -1.
   */
  setLandmarks(points, colours, selected = -1) {
    this.landmarkIndices = null;
    this.landmarkData = points ? { points, colours, selected } : null;
    this._uploadLandmarks();
  }

  /** Landmarks that are vertices (a model's): drawn where the vertices are now. */
  setLandmarkVertices(indices, colour = [250, 250, 250]) {
    this.landmarkIndices = indices;
    this.landmarkColour = colour;
    this._landmarksFromIndices();
  }

  _landmarksFromIndices() {
    const idx = this.landmarkIndices;
    const p = this.mesh.positions;
    const points = new Float32Array(idx.length * 3);
    const colours = new Float32Array(idx.length * 3);
    idx.forEach((v, i) => {
      for (let k = 0; k < 3; k++) { points[3 * i + k] = p[3 * v + k]; colours[3 * i + k] = this.landmarkColour[k]; }
    });
    this.landmarkData = { points, colours, selected: -1 };
    this._uploadLandmarks();
  }

  _uploadLandmarks() {
    const gl = this.gl;
    const data = this.landmarkData;
    this.nLandmarks = 0;
    if (!data) { this.requestDraw(); return; }
    const n = data.points.length / 3;
    const position = [], colour = [], size = [];
    const big = Math.max(7, this.canvas.width / 70);
    for (let i = 0; i < n; i++) {
      const p = data.points.subarray(3 * i, 3 * i + 3);
      if (!p.every(Number.isFinite)) continue;
      position.push(...p);
      colour.push(...Array.from(data.colours.subarray(3 * i, 3 * i + 3), (c) => c / 255));
      size.push(i === data.selected ? big * 1.6 : big);
    }
    this.nLandmarks = size.length;
    if (!this.pointVao) this.pointVao = gl.createVertexArray();
    const attrib = (name, values, width) => {
      const key = `point-${name}`;
      this.buffers[key] = this.buffers[key] || gl.createBuffer();
      gl.bindVertexArray(this.pointVao);
      gl.bindBuffer(gl.ARRAY_BUFFER, this.buffers[key]);
      gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(values), gl.DYNAMIC_DRAW);
      const at = this.points.attribute(name);
      gl.enableVertexAttribArray(at);
      gl.vertexAttribPointer(at, width, gl.FLOAT, false, 0, 0);
      gl.bindVertexArray(null);
    };
    attrib("aPos", position, 3);
    attrib("aColour", colour, 3);
    attrib("aSize", size, 1);
    this.requestDraw();
  }

  _expand(values, width) {
    if (!this.mesh.expanded || values === null) return values;
    const t = this.mesh.triangles;
    const out = new Float32Array(t.length * width);
    for (let c = 0; c < t.length; c++) {
      const v = t[c] * width;
      for (let k = 0; k < width; k++) out[c * width + k] = values[v + k];
    }
    return out;
  }

  _uploadNormals(update = false) {
    this.mesh.normals = vertexNormals(this.mesh.positions, this.mesh.triangles, this.mesh.normals);
    this._upload("normal", this._expand(this.mesh.normals, 3), 3, update);
  }

  _upload(name, data, width, update = false) {
    const gl = this.gl;
    const names = { position: "aPos", normal: "aNormal", colour: "aColour", uv: "aUv" };
    const key = `surface-${name}`;
    const fresh = !this.buffers[key];
    if (fresh) this.buffers[key] = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, this.buffers[key]);
    if (update && !fresh && this.buffers[`${key}-length`] === data.length) {
      gl.bufferSubData(gl.ARRAY_BUFFER, 0, data);
    } else {
      gl.bufferData(gl.ARRAY_BUFFER, data, gl.DYNAMIC_DRAW);
      this.buffers[`${key}-length`] = data.length;
    }
    gl.bindVertexArray(this.vao);
    const at = this.surface.attribute(names[name]);
    if (at >= 0) {
      gl.enableVertexAttribArray(at);
      gl.vertexAttribPointer(at, width, gl.FLOAT, false, 0, 0);
    }
    if (name === "position") {
      // the wireframe's program reads the same positions (attribute 0 in both)
      this.linePositionAt = this.lines.attribute("aPos");
    }
    gl.bindVertexArray(null);
  }

  _wireframe() {
    const gl = this.gl;
    if (this._edgesFor !== this.mesh) {
      const edges = uniqueEdges(this.mesh.triangles, this.mesh.nPoints, this.mesh.expanded);
      this.lineVao = this.lineVao || gl.createVertexArray();
      gl.bindVertexArray(this.lineVao);
      this.buffers.edges = this.buffers.edges || gl.createBuffer();
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, this.buffers.edges);
      gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, edges, gl.STATIC_DRAW);
      gl.bindVertexArray(null);
      this.nEdgeIndices = edges.length;
      this._edgesFor = this.mesh;
    }
    gl.bindVertexArray(this.lineVao);
    gl.bindBuffer(gl.ARRAY_BUFFER, this.buffers["surface-position"]);
    gl.enableVertexAttribArray(this.linePositionAt);
    gl.vertexAttribPointer(this.linePositionAt, 3, gl.FLOAT, false, 0, 0);
  }

  // -- camera ------------------------------------------------------------------------
  /** Half the width and height the view shows (mm), and the depth range. */
  extent() {
    const h = (this.radius * MARGIN) / this.camera.zoom;
    const aspect = this.canvas.width / this.canvas.height;
    return aspect >= 1 ? [h * aspect, h, 4 * this.radius] : [h, h / aspect, 4 * this.radius];
  }

  rotation() {
    return viewRotation(this.camera.yaw, this.camera.pitch);
  }

  /** Mesh-frame point -> view frame (mm). */
  toView(p) {
    const R = this.rotation();
    const t = this.camera.target;
    const d = [p[0] - t[0], p[1] - t[1], p[2] - t[2]];
    return [dot(R[0], d), dot(R[1], d), dot(R[2], d)];
  }

  /** Page (client) coordinates and view depth of a mesh-frame point (mm). */
  project(p) {
    const v = this.toView(p);
    const [hx, hy] = this.extent();
    const rect = this.canvas.getBoundingClientRect();
    return [rect.left + ((v[0] / hx + 1) / 2) * rect.width,
      rect.top + ((1 - v[1] / hy) / 2) * rect.height, -v[2]];
  }

  /** View-plane offset (mm from the target, along r and u) of a page position. */
  _planeOffset(clientX, clientY) {
    const rect = this.canvas.getBoundingClientRect();
    const [hx, hy] = this.extent();
    return [(((clientX - rect.left) / rect.width) * 2 - 1) * hx,
      (1 - ((clientY - rect.top) / rect.height) * 2) * hy];
  }

  setCamera(changes) {
    Object.assign(this.camera, changes);
    this.camera.pitch = Math.max(-PITCH_LIMIT, Math.min(PITCH_LIMIT, this.camera.pitch));
    this.camera.zoom = Math.max(ZOOM_RANGE[0], Math.min(ZOOM_RANGE[1], this.camera.zoom));
    if (this.onCamera) this.onCamera(this.camera);
    this.requestDraw();
  }

  /** Turn by yaw/pitch degrees about `pivot` (mesh frame): it stays where it is drawn. */
  orbit(dYaw, dPitch, pivot) {
    const before = this.toView(pivot);
    const yaw = this.camera.yaw + dYaw;
    const pitch = Math.max(-PITCH_LIMIT, Math.min(PITCH_LIMIT, this.camera.pitch + dPitch));
    const R = viewRotation(yaw, pitch);
    // target' = pivot - R'^T before
    const target = [0, 1, 2].map((k) => pivot[k] - (R[0][k] * before[0] + R[1][k] * before[1] + R[2][k] * before[2]));
    this.setCamera({ yaw, pitch, target });
  }

  /** Move the view by (dx, dy) page pixels. */
  pan(dx, dy) {
    const rect = this.canvas.getBoundingClientRect();
    const [hx, hy] = this.extent();
    const R = this.rotation();
    const ox = (-dx / rect.width) * 2 * hx;
    const oy = (dy / rect.height) * 2 * hy;
    const t = this.camera.target;
    this.setCamera({ target: [0, 1, 2].map((k) => t[k] + ox * R[0][k] + oy * R[1][k]) });
  }

  /** Zoom by `factor` keeping the point under the page position where it is. */
  zoomAt(clientX, clientY, factor) {
    const zoom = Math.max(ZOOM_RANGE[0], Math.min(ZOOM_RANGE[1], this.camera.zoom * factor));
    const f = zoom / this.camera.zoom;
    const [ox, oy] = this._planeOffset(clientX, clientY);
    const R = this.rotation();
    const t = this.camera.target;
    const s = 1 - 1 / f;
    this.setCamera({ zoom, target: [0, 1, 2].map((k) => t[k] + s * (ox * R[0][k] + oy * R[1][k])) });
  }

  reset() {
    this.setCamera({ ...this.home, target: this.home.target.slice() });
  }

  // -- picking -----------------------------------------------------------------------
  /**
   * The surface point under a page position: {triangle, weights (3), point (mesh mm),
   * depth} of the nearest triangle the view ray meets (either side), or null.
   */
  pick(clientX, clientY) {
    if (!this.mesh) return null;
    const [ox, oy] = this._planeOffset(clientX, clientY);
    const R = this.rotation();
    const t = this.camera.target;
    const [, , depth] = this.extent();
    const origin = [0, 1, 2].map((k) => t[k] + ox * R[0][k] + oy * R[1][k] + depth * R[2][k]);
    const dir = [-R[2][0], -R[2][1], -R[2][2]];
    const p = this.mesh.positions;
    const tri = this.mesh.triangles;
    let best = null;
    let bestT = Infinity;
    // Moller-Trumbore on every triangle (a 100k-triangle scan: a few ms)
    for (let i = 0; i < tri.length; i += 3) {
      const a = 3 * tri[i], b = 3 * tri[i + 1], c = 3 * tri[i + 2];
      const e1x = p[b] - p[a], e1y = p[b + 1] - p[a + 1], e1z = p[b + 2] - p[a + 2];
      const e2x = p[c] - p[a], e2y = p[c + 1] - p[a + 1], e2z = p[c + 2] - p[a + 2];
      const hx = dir[1] * e2z - dir[2] * e2y, hy = dir[2] * e2x - dir[0] * e2z, hz = dir[0] * e2y - dir[1] * e2x;
      const det = e1x * hx + e1y * hy + e1z * hz;
      if (Math.abs(det) < 1e-12) continue;
      const inv = 1 / det;
      const sx = origin[0] - p[a], sy = origin[1] - p[a + 1], sz = origin[2] - p[a + 2];
      const u = (sx * hx + sy * hy + sz * hz) * inv;
      if (u < 0 || u > 1) continue;
      const qx = sy * e1z - sz * e1y, qy = sz * e1x - sx * e1z, qz = sx * e1y - sy * e1x;
      const v = (dir[0] * qx + dir[1] * qy + dir[2] * qz) * inv;
      if (v < 0 || u + v > 1) continue;
      const d = (e2x * qx + e2y * qy + e2z * qz) * inv;
      if (d > 0 && d < bestT) {
        bestT = d;
        best = { triangle: i / 3, weights: [1 - u - v, u, v] };
      }
    }
    if (!best) return null;
    const k = best.triangle * 3;
    best.point = [0, 1, 2].map((axis) => best.weights.reduce(
      (sum, w, corner) => sum + w * p[3 * tri[k + corner] + axis], 0));
    best.depth = bestT - depth;
    return best;
  }

  /** Whether a mesh-frame point is not hidden by the surface (as the landmarks are drawn). */
  visible(point) {
    const [x, y, depth] = this.project(point);
    const hit = this.pick(x, y);
    return !hit || depth <= hit.depth + LANDMARK_LIFT * this.radius;
  }

  // -- drawing -----------------------------------------------------------------------
  requestDraw() {
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => {
      this.pending = false;
      if (this.beforeDraw) this.beforeDraw(); // e.g. the explorer's morph, once a frame
      this.draw();
    });
  }

  draw() {
    const start = performance.now();
    const gl = this.gl;
    const width = this.canvas.width, height = this.canvas.height;
    gl.viewport(0, 0, width, height);
    gl.clearColor(...BACKGROUND, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    if (!this.mesh) return;
    const R = this.rotation();
    const t = this.camera.target;
    // column-major 4x4: rows of R, translation -R t
    const view = new Float32Array([
      R[0][0], R[1][0], R[2][0], 0, R[0][1], R[1][1], R[2][1], 0, R[0][2], R[1][2], R[2][2], 0,
      -dot(R[0], t), -dot(R[1], t), -dot(R[2], t), 1]);
    const [hx, hy, depth] = this.extent();
    const scale = [1 / hx, 1 / hy, 1 / depth];
    gl.enable(gl.DEPTH_TEST);
    gl.depthFunc(gl.LEQUAL);
    gl.disable(gl.CULL_FACE);
    const s = this.surface;
    gl.useProgram(s.program);
    gl.uniformMatrix4fv(s.uniforms.uView, false, view);
    gl.uniform3fv(s.uniforms.uScale, scale);
    const mode = this.options.textured ? (this.hasTexture ? 2 : this.hasColours ? 1 : 0) : 0;
    gl.uniform1i(s.uniforms.uMode, mode);
    if (mode === 2) {
      gl.activeTexture(gl.TEXTURE0);
      gl.bindTexture(gl.TEXTURE_2D, this.texture);
      gl.uniform1i(s.uniforms.uTexture, 0);
    }
    const wire = this.options.wireframe;
    if (wire) {
      gl.enable(gl.POLYGON_OFFSET_FILL);
      gl.polygonOffset(1, 1);
    }
    gl.bindVertexArray(this.vao);
    if (this.mesh.expanded) gl.drawArrays(gl.TRIANGLES, 0, this.count);
    else gl.drawElements(gl.TRIANGLES, this.count, gl.UNSIGNED_INT, 0);
    gl.disable(gl.POLYGON_OFFSET_FILL);
    if (wire) {
      gl.useProgram(this.lines.program);
      gl.uniformMatrix4fv(this.lines.uniforms.uView, false, view);
      gl.uniform3fv(this.lines.uniforms.uScale, scale);
      this._wireframe();
      gl.drawElements(gl.LINES, this.nEdgeIndices, gl.UNSIGNED_INT, 0);
    }
    if (this.options.landmarks && this.nLandmarks) {
      const pr = this.points;
      gl.useProgram(pr.program);
      gl.uniformMatrix4fv(pr.uniforms.uView, false, view);
      gl.uniform3fv(pr.uniforms.uScale, scale);
      gl.uniform1f(pr.uniforms.uLift, LANDMARK_LIFT * this.radius);
      gl.bindVertexArray(this.pointVao);
      gl.drawArrays(gl.POINTS, 0, this.nLandmarks);
    }
    gl.bindVertexArray(null);
    this.frames += 1;
    this.canvas.dataset.frames = String(this.frames);
    if (this.firstMeshFrame === undefined) this.firstMeshFrame = performance.now(); // first paint
    this.drawMs = performance.now() - start;
  }

  /** Draw now and read the pixels back: {width, height, data (base64 RGBA, bottom row first)}. */
  snapshot() {
    this.draw();
    const gl = this.gl;
    const w = this.canvas.width, h = this.canvas.height;
    const data = new Uint8Array(w * h * 4);
    gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, data);
    let text = "";
    for (let i = 0; i < data.length; i += 0x8000) text += String.fromCharCode(...data.subarray(i, i + 0x8000));
    return { width: w, height: h, data: btoa(text) };
  }

  // -- pointer -----------------------------------------------------------------------
  // Left drag turns about the surface point under the pointer (or the view's centre),
  // right or middle drag (or Ctrl + left) pans, the wheel zooms about the pointer,
  // double-click resets. `onPointerDown(event)` may claim a left drag (return true): it
  // then gets `onDrag(event)` and `onDragEnd(event)` instead.
  _listen() {
    const c = this.canvas;
    c.addEventListener("contextmenu", (event) => event.preventDefault());
    c.addEventListener("pointerdown", (event) => {
      if (!this.mesh) return;
      c.setPointerCapture(event.pointerId);
      event.preventDefault();
      if (event.button === 0 && !event.ctrlKey && this.onPointerDown && this.onPointerDown(event)) {
        this.interaction = { kind: "claimed", x: event.clientX, y: event.clientY };
        return;
      }
      const pan = event.button === 1 || event.button === 2 || event.ctrlKey;
      let pivot = this.camera.target.slice();
      if (!pan) {
        const hit = this.pick(event.clientX, event.clientY);
        if (hit) pivot = hit.point;
      }
      this.interaction = { kind: pan ? "pan" : "orbit", x: event.clientX, y: event.clientY, pivot };
    });
    c.addEventListener("pointermove", (event) => {
      const it = this.interaction;
      if (!it) return;
      if (it.kind === "claimed") { if (this.onDrag) this.onDrag(event); return; }
      const dx = event.clientX - it.x, dy = event.clientY - it.y;
      it.x = event.clientX;
      it.y = event.clientY;
      if (it.kind === "pan") this.pan(dx, dy);
      else this.orbit(-0.5 * dx, 0.5 * dy, it.pivot);
    });
    const end = (event) => {
      const it = this.interaction;
      this.interaction = null;
      if (it && it.kind === "claimed" && this.onDragEnd) this.onDragEnd(event);
    };
    c.addEventListener("pointerup", end);
    c.addEventListener("pointercancel", end);
    c.addEventListener("wheel", (event) => {
      event.preventDefault();
      this.zoomAt(event.clientX, event.clientY, Math.exp(-event.deltaY / 500));
    }, { passive: false });
    c.addEventListener("dblclick", () => this.reset());
  }
}

function bounds(positions) {
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < positions.length; i += 3) {
    for (let k = 0; k < 3; k++) {
      lo[k] = Math.min(lo[k], positions[i + k]);
      hi[k] = Math.max(hi[k], positions[i + k]);
    }
  }
  const centre = lo.map((l, k) => (l + hi[k]) / 2);
  let radius = 0;
  for (let i = 0; i < positions.length; i += 3) {
    radius = Math.max(radius, Math.hypot(positions[i] - centre[0], positions[i + 1] - centre[1], positions[i + 2] - centre[2]));
  }
  return [centre, radius || 1];
}

function colourFloats(colours, n) {
  if (colours === null) return new Float32Array(3 * n).fill(0.78);
  if (colours instanceof Float32Array) return colours;
  const out = new Float32Array(colours.length);
  for (let i = 0; i < colours.length; i++) out[i] = colours[i] / 255;
  return out;
}
