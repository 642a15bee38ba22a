// Shared helpers of the morphable serve pages (plain ES module, no dependencies).

/**
 * Call the JSON API; resolves to the parsed answer, rejects with the server's message.
 * `pending`: the promise of a fetch of the same GET already made (early.js), awaited instead.
 */
export async function api(path, body, pending) {
  const options = body === undefined ? {} : {
    method: "POST",
    headers: { "Content-Type": "application/json" },
    body: JSON.stringify(body),
  };
  let response;
  try {
    response = await (pending || fetch(path, options));
  } catch (error) {
    throw new Error(`the server does not answer (${error.message})`);
  }
  const type = response.headers.get("Content-Type") || "";
  if (!type.startsWith("application/json")) {
    if (!response.ok) throw new Error(`${path}: HTTP ${response.status}`);
    return response;
  }
  const data = await response.json();
  if (!response.ok) throw new Error(data.error || `HTTP ${response.status}`);
  return data;
}

/** Show a message in the page's #message bar ("error", "ok" or "info"). */
export function say(text, kind = "info") {
  const bar = document.getElementById("message");
  if (!bar) return;
  bar.textContent = text;
  bar.className = `message ${kind}`;
  bar.hidden = !text;
}

/** Report an error in the message bar (for .catch handlers). */
export function fail(error) {
  say(error.message || String(error), "error");
}

/** A checkbox's state by id. */
export function checked(id) {
  const box = document.getElementById(id);
  return Boolean(box && box.checked);
}

/** An element with optional attributes, class and children. */
export function element(tag, props = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(props)) {
    if (key === "class") node.className = value;
    else if (key === "text") node.textContent = value;
    else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else node.setAttribute(key, value);
  }
  for (const child of children) node.append(child);
  return node;
}

/** Save a Blob as a download named `name`. */
export function download(blob, name) {
  const url = URL.createObjectURL(blob);
  const link = element("a", { href: url, download: name });
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10000);
}

const TYPED = { float32: Float32Array, uint32: Uint32Array, int32: Int32Array, uint8: Uint8Array };

/**
 * Fetch a typed-array container (morphable.serve.binary): resolves to
 * {arrays: {name: TypedArray (flat, C order)}, shapes: {name: [...]}, meta, bytes}.
 * `pending`: the promise of a fetch of `path` already made (early.js), awaited instead.
 */
export async function readArrays(path, pending) {
  let response;
  try {
    response = await (pending || fetch(path));
  } catch (error) {
    throw new Error(`the server does not answer (${error.message})`);
  }
  if ((response.headers.get("Content-Type") || "").startsWith("application/json")) {
    const data = await response.json();
    throw new Error(data.error || `HTTP ${response.status}`);
  }
  if (!response.ok) throw new Error(`${path}: HTTP ${response.status}`);
  const buffer = await response.arrayBuffer();
  const magic = new TextDecoder().decode(new Uint8Array(buffer, 0, 4));
  if (magic !== "MMA1") throw new Error(`${path}: not a typed-array answer`);
  const length = new DataView(buffer).getUint32(4, true);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 8, length)));
  const arrays = {}, shapes = {};
  for (const [name, entry] of Object.entries(header.arrays)) {
    const Type = TYPED[entry.dtype];
    arrays[name] = new Type(buffer, entry.offset, entry.nbytes / Type.BYTES_PER_ELEMENT);
    shapes[name] = entry.shape;
  }
  return { arrays, shapes, meta: header.meta, bytes: buffer.byteLength };
}

/** Load an image URL into an <img> (resolves when decoded). */
export function loadImage(url) {
  return new Promise((resolve, reject) => {
    const image = new Image();
    image.onload = () => resolve(image);
    image.onerror = () => reject(new Error(`${url}: the image did not load`));
    image.src = url;
  });
}

/**
 * The requests early.js made for this page's `?path=`, taken once: {path, ...} or null
 * when it made none, or when `path` is not the one it asked for.
 */
export function takeEarly(path) {
  const early = window.earlyRequests;
  window.earlyRequests = null;
  return early && early.path === path ? early : null;
}
