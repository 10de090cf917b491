// The map page: talks only to geolocate's /v1 API; Leaflet (L) is the system's copy.
"use strict";

(function () {
  const $ = (id) => document.getElementById(id);
  const form = $("query");
  const collectionSelect = $("collection");
  const photoInput = $("photo");
  const drop = $("drop");
  const preview = $("preview");
  const radiusInput = $("radius");
  const topKInput = $("top-k");
  const localizeButton = $("localize");
  const statusLine = $("status");
  const answerBox = $("answer");
  const resultList = $("results");

  // The pool's "agreeing" distance (PoolParams.consistent_m): results this near the best
  // one are the ones the estimate averages, so the error circle is drawn around them.
  const CONSISTENT_M = 100;
  const MIN_ERROR_M = 10;

  let collections = [];
  let photo = null; // the File chosen or dropped
  let previewUrl = null;
  let jsonUrl = null;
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
  const searchedLayer = L.layerGroup().addTo(map);
  const priorLayer = L.layerGroup().addTo(map);
  const hitsLayer = L.layerGroup().addTo(map);
  const estimateLayer = L.layerGroup().addTo(map);
  let hitMarkers = [];

  // --- helpers -----------------------------------------------------------------------
  function el(tag, attrs, ...children) {
    const node = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (k === "class") node.className = v;
      else if (k === "text") node.textContent = v;
      else node.setAttribute(k, v);
    }
    for (const child of children) {
      if (child !== null && child !== undefined) {
        node.append(child);
      }
    }
    return node;
  }

  function setStatus(text, isError) {
    statusLine.textContent = text;
    statusLine.classList.toggle("error", Boolean(isError));
  }

  function metres(lat1, lon1, lat2, lon2) {
    return L.latLng(lat1, lon1).distanceTo(L.latLng(lat2, lon2));
  }

  function fixed(x, digits) {
    return Number(x).toFixed(digits);
  }

  function basename(path) {
    return String(path || "").split(/[\\/]/).pop();
  }

  function thumbUrl(imageId) {
    const name = encodeURIComponent(collectionSelect.value);
    return `/v1/collections/${name}/images/${encodeURIComponent(imageId)}/thumbnail`;
  }

  // A problem+json answer carries the CLI's one-line message in "detail".
  async function problem(response) {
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

  async function getJson(url) {
    const response = await fetch(url, { headers: { Accept: "application/json" } });
    if (!response.ok) throw new Error(await problem(response));
    return response.json();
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
    clearAnswer();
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

  // --- asking and showing ------------------------------------------------------------
  function clearAnswer() {
    answerBox.hidden = true;
    resultList.replaceChildren();
    $("matches-title").hidden = true;
    searchedLayer.clearLayers();
    hitsLayer.clearLayers();
    estimateLayer.clearLayers();
    hitMarkers = [];
  }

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
    clearAnswer();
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
    show(answer);
  }

  // The estimate is the inlier-weighted mean of the best result and those that agree with
  // it; the circle is their inlier-weighted spread around it (at least MIN_ERROR_M).
  function errorRadius(answer) {
    const est = answer.estimate;
    const results = answer.results || [];
    if (results.length === 0) return MIN_ERROR_M;
    const best = results[0];
    let sum = 0;
    let weight = 0;
    for (const r of results) {
      if (metres(best.lat, best.lon, r.lat, r.lon) <= CONSISTENT_M) {
        sum += r.score * metres(est.lat, est.lon, r.lat, r.lon) ** 2;
        weight += r.score;
      }
    }
    return Math.max(weight > 0 ? Math.sqrt(sum / weight) : 0, MIN_ERROR_M);
  }

  function show(answer) {
    const est = answer.estimate || {};
    const results = answer.results || [];
    const known = Boolean(est.known) && est.lat !== null && est.lat !== undefined;
    const bounds = L.latLngBounds([]);

    if (jsonUrl) URL.revokeObjectURL(jsonUrl);
    jsonUrl = URL.createObjectURL(
      new Blob([JSON.stringify(answer, null, 1)], { type: "application/json" }),
    );
    $("json-link").href = jsonUrl;

    // The cells searched, from the answer's explanation.
    const searched = new Set(((answer.explain || {}).cells_searched || []).map(Number));
    const shown = cellFeatures.filter((f) => searched.has(Number(f.properties.cell_id)));
    if (shown.length > 0) {
      const layer = L.geoJSON(shown, {
        style: { color: "#1f6feb", weight: 1.2, fillOpacity: 0.04 },
        interactive: false,
      });
      searchedLayer.addLayer(layer);
    }

    const verdict = $("verdict");
    const confidence = Number(est.confidence || 0);
    const kind = est.calibrated ? "the probability that it is right"
      : "the inlier-lead curve, not a probability";
    if (known) {
      const r = errorRadius(answer);
      verdict.textContent = "Estimated position";
      verdict.className = "verdict found";
      $("where").textContent = `${fixed(est.lat, 6)}, ${fixed(est.lon, 6)}`;
      $("where").hidden = false;
      $("detail").textContent =
        `Confidence ${fixed(confidence, 2)} (${kind}). Circle: ${Math.round(r)} m, the ` +
        "inlier-weighted spread of the database photos that agree.";
      L.circle([est.lat, est.lon], {
        radius: r, color: "#d62828", weight: 2, fillOpacity: 0.12, interactive: false,
      }).addTo(estimateLayer);
      const marker = L.marker([est.lat, est.lon], {
        icon: L.divIcon({ className: "est-icon", html: "<span></span>", iconSize: [22, 22] }),
        title: `estimate, confidence ${fixed(confidence, 2)}`,
        alt: "estimate",
        zIndexOffset: 1000,
      }).addTo(estimateLayer);
      marker.bindPopup(
        el("div", {},
          el("strong", { text: "Estimate" }),
          el("div", { text: `${fixed(est.lat, 6)}, ${fixed(est.lon, 6)}` }),
          el("div", { text: `confidence ${fixed(confidence, 2)}` })),
      );
      bounds.extend(L.latLng(est.lat, est.lon).toBounds(2 * r));
    } else {
      verdict.textContent = "Place not in the database";
      verdict.className = "verdict unknown";
      $("where").hidden = true;
      $("where").textContent = "";
      $("detail").textContent = results.length === 0
        ? (searched.size === 0 && (answer.notes || []).length > 0
          ? "No cell to search (see the note)."
          : "No database photo matched it.")
        : `The best match's confidence ${fixed(confidence, 2)} (${kind}) is below the ` +
          "threshold: the photos below matched too weakly to say.";
    }
    const notes = answer.notes || [];
    if (notes.length > 0) {
      $("detail").append(el("br"), "Note: " + notes.join(" "));
    }
    answerBox.hidden = false;
    answerBox.scrollIntoView({ block: "nearest" });

    results.forEach((r, i) => addResult(r, i, est, known));
    $("matches-title").hidden = results.length === 0;
    for (const m of hitMarkers) bounds.extend(m.getLatLng());
    if (prior !== null && radius() !== null && !known && results.length === 0) {
      bounds.extend(L.latLng(prior.lat, prior.lon).toBounds(2 * radius()));
    }
    if (bounds.isValid()) map.fitBounds(bounds, { padding: [40, 40], maxZoom: 19 });
  }

  function matchInfo(r, est, known) {
    const lines = [
      `rank ${r.rank}: ${r.score} inliers, ${r.votes} votes`,
      `${fixed(r.lat, 6)}, ${fixed(r.lon, 6)}`,
    ];
    if (known) lines.push(`${Math.round(metres(est.lat, est.lon, r.lat, r.lon))} m from the estimate`);
    if (r.cells && r.cells.length) lines.push(`cells ${r.cells.join(", ")}`);
    return lines;
  }

  function popupFor(r, est, known) {
    const pair = el("div", { class: "pair" });
    if (previewUrl) {
      pair.append(el("figure", {},
        el("img", { src: previewUrl, alt: "the query photo" }),
        el("figcaption", { text: "query" })));
    }
    pair.append(el("figure", {},
      el("img", { src: thumbUrl(r.image_id), alt: `database photo ${basename(r.path)}` }),
      el("figcaption", { text: basename(r.path) })));
    const info = el("div", { class: "info" });
    for (const line of matchInfo(r, est, known)) info.append(el("div", { text: line }));
    return el("div", { class: "match-popup" }, pair, info);
  }

  function addResult(r, i, est, known) {
    const marker = L.marker([r.lat, r.lon], {
      icon: L.divIcon({
        className: "hit-icon" + (i === 0 ? " best" : ""),
        html: `<span>${Number(r.rank)}</span>`,
        iconSize: [24, 24],
      }),
      title: `rank ${r.rank}: ${r.score} inliers`,
      alt: `database photo, rank ${r.rank}`,
      zIndexOffset: 100 - i,
    }).addTo(hitsLayer);
    marker.bindPopup(() => popupFor(r, est, known), { maxWidth: 320, minWidth: 220 });
    hitMarkers.push(marker);

    const button = el("button", { type: "button", class: "result" },
      el("img", { src: thumbUrl(r.image_id), alt: "", loading: "lazy", width: "64", height: "48" }),
      el("span", { class: "result-text" },
        el("strong", { text: `${r.rank}. ${r.score} inliers` }),
        el("span", { text: `${r.votes} votes · ${basename(r.path)}` })));
    button.addEventListener("click", () => {
      map.setView(marker.getLatLng(), Math.max(map.getZoom(), 17));
      marker.openPopup();
    });
    resultList.append(el("li", {}, button));
  }

  drawPrior();
  loadCollections();
})();
