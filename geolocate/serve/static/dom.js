// Small helpers the page's modules share: DOM building, numbers, and asking the API.

export const $ = (id) => document.getElementById(id);

// el("div", {class: "x", text: "y"}, child, ...): text goes in as text, never as HTML.
export function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === "class") node.className = v;
    else if (k === "text") node.textContent = v;
    else node.setAttribute(k, v);
  }
  for (const child of children) {
    if (child !== null && child !== undefined) node.append(child);
  }
  return node;
}

export function metres(lat1, lon1, lat2, lon2) {
  return L.latLng(lat1, lon1).distanceTo(L.latLng(lat2, lon2));
}

export function fixed(x, digits) {
  return Number(x).toFixed(digits);
}

export function basename(path) {
  return String(path || "").split(/[\\/]/).pop();
}

export function thumbUrl(collection, imageId) {
  const name = encodeURIComponent(collection);
  return `/v1/collections/${name}/images/${encodeURIComponent(imageId)}/thumbnail`;
}

// A problem+json answer carries the CLI's one-line message in "detail".
export async function problem(response) {
  let text = `${response.status} ${response.statusText}`;
  try {
    const body = await response.json();
    text = body.detail || body.title || text;
    if (body.request_id) text += ` (request ${body.request_id})`;
  } catch (e) {
    // not JSON: the status line says enough
  }
  return text;
}

export async function getJson(url) {
  const response = await fetch(url, { headers: { Accept: "application/json" } });
  if (!response.ok) throw new Error(await problem(response));
  return response.json();
}
