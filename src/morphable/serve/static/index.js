import { api, say, fail } from "/static/common.js";

api("/api/info").then((info) => {
  document.getElementById("root").textContent = info.root;
  document.getElementById("summary").textContent = info.problem
    ? "" : `(${info.n_scans} scans, ${info.layout} layout)`;
  if (info.problem) say(`no dataset of scans here: ${info.problem}`, "info");
}).catch(fail);
