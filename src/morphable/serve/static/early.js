// Loaded by viewer.html and explorer.html as a plain script at the top of <head> (not a
// module, not deferred): asks at once for the data of the file the page's `?path=` names,
// so that the server reads it while the page's modules load and its WebGL context and
// shaders are made (a few hundred ms in a software renderer). The page's module takes
// these requests (common.js `takeEarly`) instead of making its own.
(() => {
  const path = new URLSearchParams(location.search).get("path");
  if (!path) return;
  const query = `path=${encodeURIComponent(path)}`;
  const requests = { path };
  if (location.pathname === "/viewer") {
    requests.data = fetch(`/api/mesh/data?${query}`);
    requests.texture = new Promise((resolve, reject) => {
      const image = new Image();
      image.onload = () => resolve(image);
      image.onerror = () => reject(new Error("the texture image did not load"));
      image.src = `/api/mesh/texture?${query}`;
    });
  } else if (location.pathname === "/explorer") {
    requests.mean = fetch(`/api/model/data?${query}&part=mean`);
    requests.info = fetch(`/api/model?${query}`);
    requests.basis = fetch(`/api/model/data?${query}&part=basis`);
  }
  for (const value of Object.values(requests)) {
    if (value instanceof Promise) value.catch(() => {}); // reported by the page, once taken
  }
  window.earlyRequests = requests;
})();
