// The JSON API: every request carries the token (asked for once, when a request needs it:
// a change, or any request on a private server). The token is kept in localStorage, and in
// a same-site cookie for what the browser fetches without these headers (the event stream,
// videos, file links); the server takes the cookie for reads only.

import { $, el } from "./dom.js";
import { state } from "./state.js";

class ApiError extends Error {
  constructor(status, body) {
    super(typeof body?.detail === "string" ? body.detail : `HTTP ${status}`);
    this.status = status;
    this.body = body;
  }
}

let tokenAsk = null;
const TOKEN_COOKIE = "dexdash_token";

function keepToken(token) {
  state.token = token;
  localStorage.setItem("dexdash-token", token);
  document.cookie = `${TOKEN_COOKIE}=${encodeURIComponent(token)}; path=/; SameSite=Strict`;
}

if (state.token) keepToken(state.token); // a token kept before: the cookie again

function tokenDialog() {
  // The dialog that asks for the token, made the first time it is needed.
  let dialog = $("#token-dialog");
  if (dialog) return dialog;
  dialog = el("dialog", { id: "token-dialog" },
    el("form", { method: "dialog", id: "token-form" },
      el("p", {}, "This server needs its access token (", el("code", { text: "DEXDASH_TOKEN" }), ")."),
      el("label", {}, "Token ", el("input", { type: "password", id: "token-input", autocomplete: "off" })),
      el("div", { class: "row" },
        el("button", { value: "cancel", type: "button", id: "token-cancel", text: "Cancel" }),
        el("button", { value: "ok", class: "primary", id: "token-ok", text: "Use token" }))));
  document.body.append(dialog);
  return dialog;
}

export function setupTokenButton() {
  // The header's "token" link: shown once a token is kept; it asks for another one.
  const button = $("#token-button");
  button.hidden = !state.token;
  button.addEventListener("click", async () => {
    const token = await askToken();
    if (token !== null) keepToken(token);
  });
}

export function askToken() {
  // One dialog at a time; every request waiting for a token gets the same answer.
  if (tokenAsk) return tokenAsk;
  tokenAsk = new Promise((resolve) => {
    const dialog = tokenDialog();
    const input = $("#token-input");
    input.value = "";
    const done = (value) => {
      dialog.close();
      tokenAsk = null;
      resolve(value);
    };
    $("#token-ok").onclick = (e) => {
      e.preventDefault();
      done(input.value.trim());
    };
    $("#token-cancel").onclick = () => done(null);
    dialog.showModal();
    input.focus();
  });
  return tokenAsk;
}

export async function api(method, path, { json, body, headers = {} } = {}) {
  for (let attempt = 0; attempt < 3; attempt++) {
    const h = { ...headers };
    if (state.token) h.Authorization = `Bearer ${state.token}`;
    let payload = body;
    if (json !== undefined) {
      h["Content-Type"] = "application/json";
      payload = JSON.stringify(json);
    }
    const response = await fetch(path, { method, headers: h, body: payload });
    if (response.status === 401) { // a change, or any request of a private server
      const token = await askToken();
      if (!token) throw new ApiError(401, { detail: "this needs the server's token" });
      keepToken(token);
      $("#token-button").hidden = false;
      continue;
    }
    const text = await response.text();
    let data = null;
    try {
      data = text ? JSON.parse(text) : null;
    } catch {
      data = { detail: text };
    }
    if (!response.ok) throw new ApiError(response.status, data);
    return data;
  }
  throw new ApiError(401, { detail: "the token was refused" });
}
