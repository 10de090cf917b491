// The map page: talks only to geolocate's /v1 API; Leaflet (L) is the system's copy.
import { AnswerView } from "./answer.js";
import { $, el, fixed, getJson, problem, thumbUrl } from "./dom.js";

const form = $("query");
const collectionSelect = $("collection");
const photoInput = $("photo");
const drop = $("drop");
const preview = $("preview");
const radiusInput = $("radius");
const topKInput = $("top-k");
const localizeButton = $("localize");
const statusLine = $("status");

let collections = [];
let photo = null; // the File chosen or dropped
let previewUrl = null;
let prior = null; // {lat, lon}
let cellFeatures = []; // GeoJSON features of the collection's current cells

// --- the map -----------------------------------------------------------------------
const map = L.map("map", { zoomControl: true, keyboard: true, worldCopyJump: true });
map.setView([20, 0], 2);
L.control.scale({ imperial: false, maxWidth: 160 }).addTo(map);
const tiles = document.querySelector('meta[name="geolocate-tiles"]');
if (tiles && tiles.content) {
  let host = "";
  try {
    host = new URL(tiles.content.replace(/[{}]/g, "")).host;
  } catch (e) {
    host = "";
  }
  L.tileLayer(tiles.content, { maxZoom: 20, attribution: host ? "Tiles: " + host : "" })
    .addTo(map);
  document.body.classList.add("with-tiles");
}
map.attributionControl.setPrefix("Leaflet");

const allCellsLayer = L.layerGroup().addTo(map);
const priorLayer = L.layerGroup().addTo(map);
const view = new AnswerView(map);

function setStatus(text, isError) {
  statusLine.textContent = text;
  statusLine.classList.toggle("error", Boolean(isError));
}

// --- collections and their cells ---------------------------------------------------
async function loadCollections() {
  try {
    const body = await getJson("/v1/collections");
    collections = Array.isArray(body) ? body : body.collections || [];
  } catch (e) {
    collectionSelect.replaceChildren(el("option", { value: "", text: "unavailable" }));
    setStatus(`Could not list the collections: ${e.message}`, true);
    return;
  }
  collectionSelect.replaceChildren();
  if (collections.length === 0) {
    collectionSelect.append(el("option", { value: "", text: "no collections" }));
    setStatus("No collections yet: `geolocate ingest PHOTOS -c NAME` makes one.", true);
    return;
  }
  for (const c of collections) {
    const images = c.n_images === undefined ? "" : ` (${c.n_images} photos)`;
    collectionSelect.append(el("option", { value: c.name, text: c.name + images }));
  }
  const wanted = new URLSearchParams(location.search).get("collection");
  if (wanted && collections.some((c) => c.name === wanted)) collectionSelect.value = wanted;
  await chooseCollection();
}

function extentOf(name) {
  const c = collections.find((x) => x.name === name);
  return c && Array.isArray(c.extent_wgs84) ? c.extent_wgs84 : null;
}

async function chooseCollection() {
  view.clear();
  allCellsLayer.clearLayers();
  cellFeatures = [];
  const name = collectionSelect.value;
  updateButton();
  if (!name) return;
  const box = extentOf(name);
  if (box) {
    map.fitBounds([[box[1], box[0]], [box[3], box[2]]], { padding: [30, 30], maxZoom: 18 });
  }
  try {
    const geo = await getJson(`/v1/collections/${encodeURIComponent(name)}/cells`);
    if (collectionSelect.value !== name) return; // another was chosen meanwhile
    cellFeatures = geo.features || [];
  } catch (e) {
    setStatus(`No cells shown: ${e.message}`, true);
    return;
  }
  if (cellFeatures.length > 0 && cellFeatures.length <= 3000) {
    const layer = L.geoJSON(cellFeatures, {
      style: { color: "#7a7a7a", weight: 0.6, fill: false, opacity: 0.6 },
      interactive: false,
    });
    allCellsLayer.addLayer(layer);
    if (!box) map.fitBounds(layer.getBounds(), { padding: [30, 30] });
  }
  setStatus(`${name}: ${cellFeatures.length} cells. Choose a photo.`);
}

// --- the prior ---------------------------------------------------------------------
function radius() {
  const r = Number(radiusInput.value);
  return Number.isFinite(r) && r > 0 ? r : null;
}

function drawPrior() {
  priorLayer.clearLayers();
  const r = radius();
  $("prior-clear").disabled = prior === null;
  if (prior === null) {
    $("prior-text").textContent = "No prior: every cell is searched.";
    return;
  }
  if (r === null) {
    $("prior-text").textContent = "Give the radius in metres (a number over 0).";
    return;
  }
  L.circle([prior.lat, prior.lon], {
    radius: r, color: "#b5179e", weight: 2, dashArray: "6 4", fillOpacity: 0.05,
    interactive: false,
  }).addTo(priorLayer);
  $("prior-text").textContent =
    `Prior: ${fixed(prior.lat, 6)}, ${fixed(prior.lon, 6)}, ${Math.round(r)} m`;
}

function setPrior(latlng) {
  const p = latlng.wrap();
  prior = { lat: p.lat, lon: p.lng };
  drawPrior();
}

map.on("click", (e) => setPrior(e.latlng));
$("prior-centre").addEventListener("click", () => setPrior(map.getCenter()));
$("prior-clear").addEventListener("click", () => {
  prior = null;
  drawPrior();
});
radiusInput.addEventListener("input", drawPrior);

// --- the photo ---------------------------------------------------------------------
function updateButton() {
  localizeButton.disabled = !(photo && collectionSelect.value);
}

function choosePhoto(file) {
  if (!file) return;
  photo = file;
  if (previewUrl) URL.revokeObjectURL(previewUrl);
  previewUrl = URL.createObjectURL(file);
  preview.src = previewUrl;
  preview.hidden = false;
  drop.classList.add("has-photo");
  drop.querySelector(".drop-text").textContent = `${file.name}: drop or choose another`;
  updateButton();
  if (collectionSelect.value) localize();
}

photoInput.addEventListener("change", () => choosePhoto(photoInput.files[0]));
for (const type of ["dragenter", "dragover"]) {
  drop.addEventListener(type, (e) => {
    e.preventDefault();
    drop.classList.add("dragging");
  });
}
for (const type of ["dragleave", "drop"]) {
  drop.addEventListener(type, () => drop.classList.remove("dragging"));
}
drop.addEventListener("drop", (e) => {
  e.preventDefault();
  const file = e.dataTransfer && e.dataTransfer.files[0];
  choosePhoto(file);
});
// A photo dropped beside the target must not make the browser leave the page.
window.addEventListener("dragover", (e) => e.preventDefault());
window.addEventListener("drop", (e) => e.preventDefault());

collectionSelect.addEventListener("change", chooseCollection);
form.addEventListener("submit", (e) => {
  e.preventDefault();
  localize();
});

// --- asking ----------------------------------------------------------------------
let asking = 0; // the newest request; an older answer arriving late is dropped
async function localize() {
  const name = collectionSelect.value;
  if (!photo || !name) return;
  const r = radius();
  if (prior !== null && r === null) {
    setStatus("The prior's radius must be a number of metres over 0.", true);
    radiusInput.focus();
    return;
  }
  const body = new FormData();
  body.append("photo", photo, photo.name);
  if (prior !== null) body.append("prior", `${prior.lat},${prior.lon},${r}`);
  const k = Number(topKInput.value);
  if (Number.isInteger(k) && k > 0) body.append("top_k", String(k));
  body.append("explain", "true");
  const mine = ++asking;
  localizeButton.disabled = true;
  view.clear();
  setStatus(`Localizing ${photo.name} in ${name}…`);
  const started = performance.now();
  let answer;
  try {
    const response = await fetch(`/v1/collections/${encodeURIComponent(name)}/localize`, {
      method: "POST", body, headers: { Accept: "application/json" },
    });
    if (!response.ok) throw new Error(await problem(response));
    answer = await response.json();
  } catch (e) {
    if (mine === asking) {
      setStatus(`${photo.name}: ${e.message}`, true);
      updateButton();
    }
    return;
  }
  if (mine !== asking) return;
  updateButton();
  const seconds = (performance.now() - started) / 1000;
  setStatus(`${photo.name}: answered in ${fixed(seconds, 2)} s.`);
  view.show(answer, {
    cells: cellFeatures,
    preview: previewUrl,
    thumb: (id) => thumbUrl(name, id),
    prior: prior === null ? null : L.latLng(prior.lat, prior.lon).toBounds(2 * r),
  });
}

drawPrior();
loadCollections();
