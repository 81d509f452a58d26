// The JSON API of the annotation server, shared by the annotation page (app.js) and the recording page (play.js):
// `api(method, url, body, extra)` sends `body` as JSON and returns the parsed answer; an answer that is not 2xx
// throws an Error carrying the server's `detail` and the HTTP status (`err.status`).

"use strict";

async function api(method, url, body, extra) {
  const opts = Object.assign({ method, headers: {} }, extra || {});
  if (body !== undefined) {
    opts.headers["Content-Type"] = "application/json";
    opts.body = JSON.stringify(body);
  }
  const r = await fetch(url, opts);
  let data = null;
  try { data = await r.json(); } catch (e) { /* not JSON */ }
  if (!r.ok) {
    const err = new Error((data && data.detail) || `${r.status} ${r.statusText}`);
    err.status = r.status;
    throw err;
  }
  return data;
}
