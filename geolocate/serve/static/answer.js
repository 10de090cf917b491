// One answer on the map and beside it: the estimate, the ranked photos, the cells searched.
import { $, basename, el, fixed, metres } from "./dom.js";

// The pool's "agreeing" distance (PoolParams.consistent_m): results this near the best
// one are the ones the estimate averages, so the error circle is drawn around them.
const CONSISTENT_M = 100;
const MIN_ERROR_M = 10;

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

function matchInfo(r, est, known) {
  const lines = [
    `rank ${r.rank}: ${r.score} inliers, ${r.votes} votes`,
    `${fixed(r.lat, 6)}, ${fixed(r.lon, 6)}`,
  ];
  if (known) {
    lines.push(`${Math.round(metres(est.lat, est.lon, r.lat, r.lon))} m from the estimate`);
  }
  if (r.cells && r.cells.length) lines.push(`cells ${r.cells.join(", ")}`);
  return lines;
}

export class AnswerView {
  constructor(map) {
    this.map = map;
    this.searched = L.layerGroup().addTo(map);
    this.hits = L.layerGroup().addTo(map);
    this.estimate = L.layerGroup().addTo(map);
    this.jsonUrl = null;
  }

  clear() {
    $("answer").hidden = true;
    $("results").replaceChildren();
    $("matches-title").hidden = true;
    this.searched.clearLayers();
    this.hits.clearLayers();
    this.estimate.clearLayers();
  }

  // context: {cells: GeoJSON features, preview: the query's object URL, thumb(id): URL,
  // prior: bounds to show when nothing else is on the map, or null}
  show(answer, context) {
    this.clear();
    const est = answer.estimate || {};
    const results = answer.results || [];
    const known = Boolean(est.known) && est.lat !== null && est.lat !== undefined;
    const bounds = L.latLngBounds([]);

    if (this.jsonUrl) URL.revokeObjectURL(this.jsonUrl);
    this.jsonUrl = URL.createObjectURL(
      new Blob([JSON.stringify(answer, null, 1)], { type: "application/json" }),
    );
    $("json-link").href = this.jsonUrl;

    // The cells searched, from the answer's explanation.
    const searched = new Set(((answer.explain || {}).cells_searched || []).map(Number));
    const shown = context.cells.filter((f) => searched.has(Number(f.properties.cell_id)));
    if (shown.length > 0) {
      this.searched.addLayer(L.geoJSON(shown, {
        style: { color: "#1f6feb", weight: 1.2, fillOpacity: 0.04 },
        interactive: false,
      }));
    }

    const confidence = Number(est.confidence || 0);
    const kind = est.calibrated ? "the probability that it is right"
      : "the inlier-lead curve, not a probability";
    const verdict = $("verdict");
    const where = $("where");
    const detail = $("detail");
    if (known) {
      const r = errorRadius(answer);
      verdict.textContent = "Estimated position";
      verdict.className = "verdict found";
      where.textContent = `${fixed(est.lat, 6)}, ${fixed(est.lon, 6)}`;
      where.hidden = false;
      detail.textContent =
        `Confidence ${fixed(confidence, 2)} (${kind}). Circle: ${Math.round(r)} m, the ` +
        "inlier-weighted spread of the database photos that agree.";
      L.circle([est.lat, est.lon], {
        radius: r, color: "#d62828", weight: 2, fillOpacity: 0.12, interactive: false,
      }).addTo(this.estimate);
      const marker = L.marker([est.lat, est.lon], {
        icon: L.divIcon({ className: "est-icon", html: "<span></span>", iconSize: [22, 22] }),
        title: `estimate, confidence ${fixed(confidence, 2)}`,
        zIndexOffset: 1000,
      }).addTo(this.estimate);
      marker.bindPopup(el("div", {},
        el("strong", { text: "Estimate" }),
        el("div", { text: `${fixed(est.lat, 6)}, ${fixed(est.lon, 6)}` }),
        el("div", { text: `confidence ${fixed(confidence, 2)}` })));
      bounds.extend(L.latLng(est.lat, est.lon).toBounds(2 * r));
    } else {
      verdict.textContent = "Place not in the database";
      verdict.className = "verdict unknown";
      where.hidden = true;
      where.textContent = "";
      if (results.length > 0) {
        detail.textContent = `The best match's confidence ${fixed(confidence, 2)} (${kind}) ` +
          "is below the threshold: the photos below matched too weakly to say.";
      } else if (searched.size === 0 && (answer.notes || []).length > 0) {
        detail.textContent = "No cell to search (see the note).";
      } else {
        detail.textContent = "No database photo matched it.";
      }
    }
    const notes = answer.notes || [];
    if (notes.length > 0) detail.append(el("br"), "Note: " + notes.join(" "));
    $("answer").hidden = false;
    $("answer").scrollIntoView({ block: "nearest" });

    results.forEach((r, i) => bounds.extend(this.addResult(r, i, est, known, context)));
    $("matches-title").hidden = results.length === 0;
    if (!bounds.isValid() && context.prior) bounds.extend(context.prior);
    if (bounds.isValid()) this.map.fitBounds(bounds, { padding: [40, 40], maxZoom: 19 });
  }

  // A numbered marker, its popup (the query beside the database photo) and a list entry.
  addResult(r, i, est, known, context) {
    const marker = L.marker([r.lat, r.lon], {
      icon: L.divIcon({
        className: "hit-icon" + (i === 0 ? " best" : ""),
        html: `<span>${Number(r.rank)}</span>`,
        iconSize: [24, 24],
      }),
      title: `rank ${r.rank}: ${r.score} inliers`,
      zIndexOffset: 100 - i,
    }).addTo(this.hits);
    marker.bindPopup(() => {
      const pair = el("div", { class: "pair" });
      if (context.preview) {
        pair.append(el("figure", {},
          el("img", { src: context.preview, alt: "the query photo" }),
          el("figcaption", { text: "query" })));
      }
      pair.append(el("figure", {},
        el("img", { src: context.thumb(r.image_id), alt: `database photo ${basename(r.path)}` }),
        el("figcaption", { text: basename(r.path) })));
      const info = el("div", { class: "info" });
      for (const line of matchInfo(r, est, known)) info.append(el("div", { text: line }));
      return el("div", { class: "match-popup" }, pair, info);
    }, { maxWidth: 320, minWidth: 220 });

    const button = el("button", { type: "button", class: "result" },
      el("img", {
        src: context.thumb(r.image_id), alt: "", loading: "lazy", width: "64", height: "48",
      }),
      el("span", { class: "result-text" },
        el("strong", { text: `${r.rank}. ${r.score} inliers` }),
        el("span", { text: `${r.votes} votes · ${basename(r.path)}` })));
    button.addEventListener("click", () => {
      this.map.setView(marker.getLatLng(), Math.max(this.map.getZoom(), 17));
      marker.openPopup();
    });
    $("results").append(el("li", {}, button));
    return marker.getLatLng();
  }
}
