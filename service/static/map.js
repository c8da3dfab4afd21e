// The map: Leaflet (vendored in static/vendor/leaflet, loaded by the page as window.L), drawn
// from the mission's own geometry in lon/lat, with an optional basemap of tiles.
//
// Layers, bottom to top, each in its own Leaflet pane: the basemap (only when the service
// names a tile server), buildings (one canvas: thousands of footprints, coloured by height,
// drawn once per pan or zoom, never per event), geofence, route so far, candidates (canvas),
// camera wedges, planned paths, trails, the route coloured by coverage with its minimum,
// guards and drones (markers that keep their size at any zoom). Panning and zooming move
// the panes as a whole (CSS transforms); layers are redrawn when a gesture ends.
//
// Local metres (a drone's data-x / data-y, trail spacing, wedge shapes) are east/north of the
// mission origin, equirectangular (well under a metre of error across a few kilometres).

const L = window.L;
const M_PER_DEG = (6378137 * Math.PI) / 180;
const TRAIL_POINTS = 240;
// How far beyond the view (a fraction of its size) each layer is drawn, so a pan shows drawn
// content until the gesture ends and the layer is redrawn (more costs more to fill).
const PADDING = 0.2;
// The buildings' opacity over a basemap (its streets and names show through a little).
const BUILDINGS_OVER_BASEMAP = 0.85;

export const HEALTH_COLOURS = { connected: "#22c55e", degraded: "#f59e0b", lost: "#ef4444" };
const VEHICLE_COLOURS = ["#38bdf8", "#a78bfa", "#2dd4bf", "#f0abfc", "#818cf8", "#fcd34d"];
const MIN_COLOUR = "#ef4444";

/** Building height classes (metres above the mission's ground), lighter = taller. */
export const HEIGHT_CLASSES = [
  { id: "h0", label: "under 10 m", below: 10, fill: "#2a3b55", stroke: "#141d2b" },
  { id: "h1", label: "10–20 m", below: 20, fill: "#34557f", stroke: "#16243a" },
  { id: "h2", label: "20–30 m", below: 30, fill: "#4272a8", stroke: "#1a2c47" },
  { id: "h3", label: "30–50 m", below: 50, fill: "#5b91cc", stroke: "#1e3454" },
  { id: "h4", label: "50 m and over", below: Infinity, fill: "#8fbdee", stroke: "#27456b" },
];
/** Buildings without a height (the planner treats them as blocking every sight line). */
export const UNKNOWN_HEIGHT = { id: "unknown", label: "height unknown", fill: "#4d3d35", stroke: "#211915" };

/** The height class of a building height (metres, null = unknown). */
export function heightClass(height) {
  if (height == null || !Number.isFinite(height)) return UNKNOWN_HEIGHT;
  return HEIGHT_CLASSES.find((c) => height < c.below);
}

/** Each building's own height (the scene's `heights`; `properties.height` from an older service). */
export function buildingHeights(scene) {
  if (Array.isArray(scene.heights)) return scene.heights;
  return scene.buildings.features.map((f) => (f.properties ? f.properties.height ?? null : null));
}

/** Colour of a route point: red at the minimum, else orange -> yellow -> green -> cyan. */
export function coverageColour(value, min, max) {
  if (value <= min + 1e-6) return MIN_COLOUR;
  const t = max > min ? Math.min(1, Math.max(0, (value - min) / (max - min))) : 1;
  const stops = [
    [0, [251, 146, 60]],
    [0.35, [253, 224, 71]],
    [0.7, [74, 222, 128]],
    [1, [34, 211, 238]],
  ];
  let i = 1;
  while (i < stops.length - 1 && t > stops[i][0]) i += 1;
  const [t0, c0] = stops[i - 1];
  const [t1, c1] = stops[i];
  const f = (t - t0) / (t1 - t0 || 1);
  const c = c0.map((v, k) => Math.round(v + f * (c1[k] - v)));
  return `rgb(${c[0]},${c[1]},${c[2]})`;
}

export function vehicleColour(id, order) {
  const i = order.indexOf(id);
  return VEHICLE_COLOURS[(i < 0 ? order.length : i) % VEHICLE_COLOURS.length];
}

export function guardsOf(plan) {
  return plan.features.filter((f) => f.properties.kind === "guard");
}

const SVG_NS = "http://www.w3.org/2000/svg"; // a namespace name, not a resource

function svg(name, attrs = {}, parent = null) {
  const node = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (parent) parent.appendChild(node);
  return node;
}

function addTitle(node, text) {
  const title = svg("title", {}, node);
  title.textContent = text;
  return title;
}

/** A marker's drawing: an SVG (of no size, overflowing) centred in a 28 px box at its point. */
function markerIcon(className, build) {
  const root = svg("svg", { class: "marker-svg" });
  build(root);
  return L.divIcon({ className, html: root, iconSize: [28, 28] });
}

function escapeHtml(text) {
  return String(text).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);
}

const latLng = (p) => [p[1], p[0]]; // GeoJSON [lon, lat] -> Leaflet [lat, lon]

/** A GeoJSON Polygon's or MultiPolygon's polygons, each a list of rings of [lon, lat]. */
function polygonsOf(geometry) {
  if (!geometry) return [];
  if (geometry.type === "Polygon") return [geometry.coordinates];
  if (geometry.type === "MultiPolygon") return geometry.coordinates;
  return [];
}

/**
 * The buildings: one canvas, drawn in a single pass, lowest height class first (taller
 * buildings over lower ones), one path per footprint (its courtyards cut out, "evenodd").
 *
 * Thousands of footprints are cheap to draw when nothing is done per footprint but the
 * drawing: their vertices are projected once, to Web Mercator pixels at zoom 0 (at zoom z a
 * point is that times 2^z), and a footprint outside the canvas is skipped by its box.
 * Leaflet's own canvas renderer (a layer per footprint, projected and clipped again at every
 * zoom) took 1.5 to 2 times as long for the same drawing. The canvas covers the view and a margin; it is redrawn when the
 * zoom changes or a pan leaves that margin, never for an event. During a gesture it moves
 * and scales with the map, as Leaflet's layers do.
 *
 * `data-draws` on the canvas counts its redraws, `data-drawn` the footprints last drawn and
 * `data-draw-ms` how long that took (script time; the browser rasterizes afterwards).
 */
const BuildingsLayer = L.Layer.extend({
  options: { pane: "buildings", padding: PADDING, opacity: 1 },

  /** `groups`: [{fill, stroke, polygons: [GeoJSON polygon rings]}], drawn in this order. */
  initialize(groups, options) {
    L.setOptions(this, options);
    this._groups = groups.map((g) => ({ fill: g.fill, stroke: g.stroke, shapes: [] }));
    this._bounds = null;
    this._draws = 0;
    this._project(groups);
  },

  getBounds() {
    return this._bounds;
  },

  setOpacity(opacity) {
    this.options.opacity = opacity;
    if (this._map) this._redraw();
  },

  onAdd() {
    this._canvas = L.DomUtil.create("canvas", "buildings-canvas leaflet-zoom-animated", this.getPane());
    this._ctx = this._canvas.getContext("2d");
    this._drawn = null;
    this._redraw();
  },

  onRemove() {
    L.DomUtil.remove(this._canvas);
    this._canvas = null;
    this._drawn = null;
  },

  getEvents() {
    return { viewreset: this._redraw, zoomend: this._redraw, resize: this._redraw, moveend: this._moved, zoomanim: this._animateZoom };
  },

  /** Every vertex to pixels at zoom 0 of the map's CRS (Leaflet's default, Web Mercator). */
  _project(groups) {
    const crs = L.CRS.EPSG3857;
    let south = 90, west = 180, north = -90, east = -180;
    groups.forEach((g, k) => {
      for (const rings of g.polygons) {
        const box = [Infinity, Infinity, -Infinity, -Infinity];
        const projected = rings.map((ring) => {
          const xy = new Float64Array(2 * ring.length);
          ring.forEach(([lon, lat], i) => {
            const p = crs.latLngToPoint(L.latLng(lat, lon), 0);
            xy[2 * i] = p.x;
            xy[2 * i + 1] = p.y;
            if (p.x < box[0]) box[0] = p.x;
            if (p.y < box[1]) box[1] = p.y;
            if (p.x > box[2]) box[2] = p.x;
            if (p.y > box[3]) box[3] = p.y;
            south = Math.min(south, lat);
            north = Math.max(north, lat);
            west = Math.min(west, lon);
            east = Math.max(east, lon);
          });
          return xy;
        });
        this._groups[k].shapes.push({ box, rings: projected });
      }
    });
    if (north >= south) this._bounds = L.latLngBounds([south, west], [north, east]);
  },

  /** After a pan: redraw only when the view is no longer inside the drawn area. */
  _moved() {
    const d = this._drawn;
    const view = this._map.getPixelBounds();
    const zoom = this._map.getZoom();
    if (d && d.zoom === zoom && d.min.x <= view.min.x && d.min.y <= view.min.y && d.max.x >= view.max.x && d.max.y >= view.max.y) return;
    this._redraw();
  },

  /** A zoom animation: scale the drawn canvas about the zoom's centre (as L.Renderer does). */
  _animateZoom(e) {
    const d = this._drawn;
    if (!d) return;
    const map = this._map;
    const scale = map.getZoomScale(e.zoom, d.zoom);
    // Leaflet's own layers use this private method for the same purpose (Leaflet 1.9.4)
    const offset = map._latLngToNewLayerPoint(d.topLeft, e.zoom, e.center);
    L.DomUtil.setTransform(this._canvas, offset, scale);
  },

  _redraw() {
    const map = this._map;
    if (!map || !this._canvas) return;
    const t0 = performance.now();
    const size = map.getSize();
    const pad = size.multiplyBy(this.options.padding).round();
    const zoom = map.getZoom();
    const min = map.getPixelBounds().min.subtract(pad); // absolute pixels at this zoom
    const w = size.x + 2 * pad.x;
    const h = size.y + 2 * pad.y;
    const topLeft = min.subtract(map.getPixelOrigin()); // the map pane's coordinates
    L.DomUtil.setPosition(this._canvas, topLeft);
    const canvas = this._canvas;
    const dpr = window.devicePixelRatio || 1;
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
    canvas.style.width = `${w}px`;
    canvas.style.height = `${h}px`;
    const ctx = this._ctx;
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    ctx.globalAlpha = this.options.opacity;
    ctx.lineWidth = 1;
    ctx.lineJoin = "round";
    const k = map.getZoomScale(zoom, 0);
    const ox = min.x;
    const oy = min.y;
    let drawn = 0;
    for (const g of this._groups) {
      ctx.fillStyle = g.fill;
      ctx.strokeStyle = g.stroke;
      for (const shape of g.shapes) {
        const b = shape.box;
        if (b[2] * k < ox || b[0] * k > ox + w || b[3] * k < oy || b[1] * k > oy + h) continue;
        ctx.beginPath();
        for (const xy of shape.rings) {
          ctx.moveTo(xy[0] * k - ox, xy[1] * k - oy);
          for (let i = 2; i < xy.length; i += 2) ctx.lineTo(xy[i] * k - ox, xy[i + 1] * k - oy);
          ctx.closePath();
        }
        ctx.fill("evenodd");
        ctx.stroke();
        drawn += 1;
      }
    }
    this._drawn = { zoom, min, max: min.add([w, h]), topLeft: map.layerPointToLatLng(topLeft) };
    this._draws += 1;
    canvas.dataset.draws = String(this._draws);
    canvas.dataset.drawn = String(drawn);
    canvas.dataset.drawMs = (performance.now() - t0).toFixed(1);
  },
});

export class MapView {
  constructor(container) {
    this.container = container;
    this.origin = null; // [lon, lat]
    this.scene = null;
    this.sceneKey = null;
    this.plan = null;
    this.vehicles = [];
    this.order = [];
    this.trails = new Map(); // vehicle id -> {metres: [[x, y]], latlngs, line: L.Polyline}
    this.markers = new Map(); // vehicle id -> {marker, parts}
    this.show = { buildings: true, candidates: false, wedges: true, paths: true, trails: true, basemap: true };
    this.fitted = false;
    this.reserveRight = 0;
    this.basemap = null;
    this.onTileError = null;

    const map = L.map(container, {
      zoomControl: false,
      attributionControl: false,
      doubleClickZoom: false,
      inertia: false,
      zoomSnap: 0.25,
      zoomDelta: 0.5,
      wheelPxPerZoomLevel: 120,
      minZoom: 2,
      maxZoom: 22,
    });
    this.map = map;
    this.panes = {};
    const panes = [
      ["buildings", 350],
      ["fence", 360],
      ["history", 370],
      ["candidates", 380],
      ["wedges", 410],
      ["paths", 420],
      ["trails", 430],
      ["route", 450],
      ["guards", 610],
      ["vehicles", 620],
    ];
    for (const [name, z] of panes) {
      const pane = map.createPane(name);
      pane.style.zIndex = String(z);
      pane.classList.add(`layer-${name}`);
      this.panes[name] = pane;
    }
    this.renderers = {
      candidates: L.canvas({ pane: "candidates", padding: PADDING }),
    };
    for (const name of ["fence", "history", "wedges", "paths", "trails", "route"]) {
      this.renderers[name] = L.svg({ pane: name, padding: PADDING });
    }
    this.groups = {};
    for (const name of ["buildings", "fence", "history", "candidates", "wedges", "paths", "trails", "route", "guards"]) {
      this.groups[name] = L.layerGroup();
      if (name !== "candidates") this.groups[name].addTo(map);
    }
    this.panes.candidates.hidden = true;
    L.control.scale({ position: "bottomleft", imperial: false, maxWidth: 160 }).addTo(map);
    this.north = new (L.Control.extend({
      onAdd() {
        const div = L.DomUtil.create("div", "north");
        const s = svg("svg", { width: 30, height: 44, viewBox: "-15 -18 30 44" }, div);
        svg("path", { d: "M0 -16 L7 6 L0 1 L-7 6 Z" }, s);
        const t = svg("text", { x: 0, y: 22, "text-anchor": "middle" }, s);
        t.textContent = "N";
        return div;
      },
    }))({ position: "topright" });
    this.north.addTo(map);
    map.on("moveend zoomend", () => this.publishView());
    map.on("dblclick", () => this.fit());
    new ResizeObserver(() => {
      if (map._loaded) map.invalidateSize({ pan: false });
    }).observe(container);
  }

  /** The view on the container's data attributes (for tests and for debugging). */
  publishView() {
    const map = this.map;
    const c = map.getCenter();
    const px = map.getPixelBounds().min;
    const d = this.container.dataset;
    d.zoom = map.getZoom().toFixed(3);
    d.center = `${c.lat.toFixed(7)},${c.lng.toFixed(7)}`;
    d.pixelOrigin = `${px.x.toFixed(1)},${px.y.toFixed(1)}`;
  }

  // -- projection and view ---------------------------------------------------------------

  /** Local metres (east, north) of a lon/lat about the mission origin. */
  project(lon, lat) {
    const [lon0, lat0] = this.origin;
    return [(lon - lon0) * Math.cos((lat0 * Math.PI) / 180) * M_PER_DEG, (lat - lat0) * M_PER_DEG];
  }

  sceneBounds() {
    const s = this.scene;
    if (s.geofence) return L.latLngBounds(s.geofence.coordinates[0].map(latLng));
    const buildings = this.buildingsLayer && this.buildingsLayer.getBounds();
    if (buildings) return L.latLngBounds(buildings.getSouthWest(), buildings.getNorthEast());
    return L.latLng(this.origin[1], this.origin[0]).toBounds(200);
  }

  fit() {
    if (!this.scene) return;
    const bounds = this.sceneBounds();
    // the drones too (those within 3 km: one reporting a wild position must not shrink the map)
    for (const v of this.vehicles) {
      if (!v.position) continue;
      const p = this.project(v.position.lon, v.position.lat);
      if (Math.hypot(p[0], p[1]) < 3000) bounds.extend([v.position.lat, v.position.lon]);
    }
    const map = this.map;
    const pad = 24;
    // leave room for the legend (bottom right) unless that shrinks the map much
    const zoomFor = (right) => map.getBoundsZoom(bounds, false, L.point(2 * pad + right, 2 * pad));
    const reserve = map.getSize().x > 700 && zoomFor(this.reserveRight) >= zoomFor(0) - 0.25;
    map.fitBounds(bounds, {
      paddingTopLeft: [pad, pad],
      paddingBottomRight: [pad + (reserve ? this.reserveRight : 0), pad],
      animate: false,
    });
    this.fitted = true;
    this.publishView();
  }

  zoomIn() {
    this.map.zoomIn();
  }

  zoomOut() {
    this.map.zoomOut();
  }

  // -- data ----------------------------------------------------------------------------

  setScene(scene) {
    if (!this.scene || this.scene.mission !== scene.mission) {
      // another mission: fit its area, forget the trails (kept across a re-fetch of the same)
      this.fitted = false;
      for (const trail of this.trails.values()) trail.line.remove();
      this.trails.clear();
    }
    this.scene = scene;
    this.origin = [scene.origin.lon, scene.origin.lat];
    this.order = scene.vehicles;
    this.drawStatic();
    if (!this.fitted) this.fit();
  }

  setPlan(plan) {
    this.plan = plan;
    this.drawPlan();
  }

  setVehicles(vehicles) {
    this.vehicles = vehicles;
    if (!this.origin) return;
    const seen = new Set();
    for (const v of vehicles) {
      if (!v.position) continue;
      seen.add(v.id);
      this.drawVehicle(v);
      this.extendTrail(v);
    }
    for (const [id, entry] of this.markers) {
      if (!seen.has(id)) {
        entry.marker.remove();
        this.markers.delete(id);
      }
    }
  }

  setShow(name, on) {
    this.show[name] = on;
    if (name === "candidates") {
      this.panes.candidates.hidden = !on;
      if (on) this.groups.candidates.addTo(this.map);
      else this.groups.candidates.remove();
    } else if (name === "buildings") {
      this.panes.buildings.hidden = !on;
    } else if (name === "basemap") {
      if (this.basemap && on) this.basemap.addTo(this.map);
      else if (this.basemap) this.basemap.remove();
    } else {
      this.panes[name].hidden = !on;
    }
  }

  /**
   * The basemap: `{url, attribution, max_zoom}` (a Leaflet tile URL template) or null. No
   * basemap, no tile layer: the page then requests no tiles at all.
   */
  setBasemap(config) {
    if (this.basemap) {
      this.basemap.remove();
      this.attribution.remove();
      this.basemap = null;
    }
    if (!config) {
      if (this.buildingsLayer) this.buildingsLayer.setOpacity(1);
      return;
    }
    this.attribution = L.control.attribution({ position: "bottomleft", prefix: false }).addTo(this.map);
    this.basemap = L.tileLayer(config.url, {
      attribution: escapeHtml(config.attribution),
      maxNativeZoom: config.max_zoom,
      maxZoom: 22,
      className: "basemap",
    });
    this.basemap.on("tileerror", (e) => this.onTileError && this.onTileError(e));
    if (this.show.basemap) this.basemap.addTo(this.map);
    if (this.buildingsLayer) this.buildingsLayer.setOpacity(BUILDINGS_OVER_BASEMAP);
  }

  // -- static layers -------------------------------------------------------------------

  drawStatic() {
    const s = this.scene;
    const G = this.groups;
    const key = `${s.mission}:${s.buildings.features.length}`;
    if (key !== this.sceneKey) {
      // the buildings of a mission never change: drawn again only for another mission
      this.sceneKey = key;
      G.buildings.clearLayers();
      const heights = buildingHeights(s);
      const groups = [...HEIGHT_CLASSES, UNKNOWN_HEIGHT].map((c) => ({ fill: c.fill, stroke: c.stroke, polygons: [], c }));
      s.buildings.features.forEach((f, i) => {
        const group = groups.find((g) => g.c === heightClass(heights[i]));
        group.polygons.push(...polygonsOf(f.geometry));
      });
      this.buildingsLayer = new BuildingsLayer(groups, { opacity: this.basemap ? BUILDINGS_OVER_BASEMAP : 1 });
      G.buildings.addLayer(this.buildingsLayer);
    }
    G.fence.clearLayers();
    if (s.geofence) {
      L.polygon(s.geofence.coordinates[0].map(latLng), {
        renderer: this.renderers.fence,
        className: "geofence",
        interactive: false,
        color: "#f59e0b",
        weight: 1.5,
        dashArray: "8 6",
        fillColor: "#f59e0b",
        fillOpacity: 0.03,
      }).addTo(G.fence);
    }
    G.candidates.clearLayers();
    for (const p of s.candidates) {
      L.circleMarker(latLng(p), {
        renderer: this.renderers.candidates,
        interactive: false,
        radius: 1.6,
        stroke: false,
        fillColor: "#7c8ba1",
        fillOpacity: 0.85,
      }).addTo(G.candidates);
    }
    this.drawHistory();
  }

  drawHistory() {
    const G = this.groups.history;
    G.clearLayers();
    const lines = this.scene.route_history.filter((line) => line.length > 1).map((line) => line.map(latLng));
    if (!lines.length) return;
    L.polyline(lines, {
      renderer: this.renderers.history,
      className: "route-history",
      interactive: false,
      color: "#33425a",
      weight: 7,
      lineCap: "round",
      lineJoin: "round",
    }).addTo(G);
  }

  addRouteHistory(line) {
    if (!this.scene) return;
    this.scene.route_history.push(line);
    this.drawHistory();
  }

  // -- the plan ------------------------------------------------------------------------

  drawPlan() {
    const G = this.groups;
    for (const name of ["wedges", "paths", "route", "guards"]) G[name].clearLayers();
    const plan = this.plan;
    if (!plan || !this.scene) return;
    const reach = this.scene.camera.reach_m;
    const fov = this.scene.camera.fov_deg;
    for (const g of guardsOf(plan)) {
      const vid = g.properties.vehicle;
      const colour = vehicleColour(vid, this.order);
      const [lon, lat] = g.geometry.coordinates;
      const style = {
        renderer: this.renderers.wedges,
        className: "wedge",
        interactive: false,
        color: colour,
        fillColor: colour,
        weight: 1,
        opacity: 0.45,
        fillOpacity: 0.09,
      };
      const wedge = fov >= 359.9
        ? L.circle([lat, lon], { ...style, radius: reach })
        : L.polygon(wedgeLatLngs(lon, lat, g.properties.heading_deg, fov, reach), style);
      wedge.addTo(G.wedges);
      const icon = markerIcon("guard", (root) => {
        svg("rect", { x: -6, y: -6, width: 12, height: 12, transform: "rotate(45)", stroke: colour }, root);
        addTitle(root, `guard of ${vid}: heading ${g.properties.heading_deg.toFixed(0)}°, ` +
          `coverage ${g.properties.coverage.toFixed(3)}, sees ${g.properties.covers.length} points`);
      });
      const marker = L.marker([lat, lon], { icon, pane: "guards", keyboard: false }).addTo(G.guards);
      marker.getElement().dataset.vehicle = vid;
    }
    for (const [vid, waypoints] of Object.entries(plan.properties.paths || {})) {
      if (waypoints.length < 2) continue;
      const path = L.polyline(waypoints.map(latLng), {
        renderer: this.renderers.paths,
        className: "flight-path",
        interactive: false,
        color: vehicleColour(vid, this.order),
        weight: 2,
        dashArray: "6 5",
        opacity: 0.85,
      }).addTo(G.paths);
      path.getElement().dataset.vehicle = vid;
    }
    this.drawRoute();
  }

  drawRoute() {
    const G = this.groups.route;
    const points = this.plan.features.filter((f) => f.properties.kind === "route_point");
    if (!points.length) return;
    const renderer = this.renderers.route;
    const values = points.map((f) => f.properties.coverage);
    const min = this.plan.properties.min_coverage;
    const max = Math.max(...values);
    const line = points.map((f) => latLng(f.geometry.coordinates));
    L.polyline(line, { renderer, className: "route-line", interactive: false, color: "#e2e8f0", weight: 2, opacity: 0.35 }).addTo(G);
    let lowest = null;
    points.forEach((f, i) => {
      const cov = f.properties.coverage;
      const isMin = cov <= min + 1e-6;
      const dot = L.circleMarker(line[i], {
        renderer,
        className: isMin ? "route-point min" : "route-point",
        radius: isMin ? 6 : 4.5,
        fillColor: coverageColour(cov, min, max),
        fillOpacity: 1,
        color: isMin ? "#ffffff" : "#0b1017",
        weight: isMin ? 2 : 1.2,
      }).addTo(G);
      const el = dot.getElement();
      el.dataset.index = f.properties.index;
      el.dataset.coverage = cov;
      addTitle(el, `route point ${f.properties.index}: coverage ${cov.toFixed(3)}` +
        ` (${f.properties.covered_by.join(", ") || "unseen"})`);
      if (isMin && lowest === null) lowest = [line[i], cov];
    });
    if (lowest) {
      const [at, cov] = lowest;
      L.circleMarker(at, { renderer, className: "min-ring", interactive: false, radius: 13, fill: false, color: MIN_COLOUR, weight: 2.5 }).addTo(G);
      L.tooltip({ permanent: true, direction: "right", className: "min-label", offset: [12, -12], interactive: false })
        .setLatLng(at)
        .setContent(`min ${cov.toFixed(3)}`)
        .addTo(G);
    }
  }

  // -- drones --------------------------------------------------------------------------

  drawVehicle(v) {
    const [x, y] = this.project(v.position.lon, v.position.lat);
    const heading = v.heading_deg ?? 0;
    const health = v.health || "lost";
    let entry = this.markers.get(v.id);
    if (!entry) {
      const parts = {};
      const icon = markerIcon("vehicle", (root) => {
        parts.halo = svg("circle", { r: 13, class: "halo" }, root);
        parts.body = svg("path", { d: "M0 -10 L7 8 L0 4 L-7 8 Z", class: "body", fill: vehicleColour(v.id, this.order) }, root);
        parts.label = svg("text", { x: 16, y: 4, class: "vehicle-label" }, root);
        parts.title = addTitle(root, "");
      });
      const marker = L.marker([v.position.lat, v.position.lon], { icon, pane: "vehicles", keyboard: false }).addTo(this.map);
      entry = { marker, parts };
      this.markers.set(v.id, entry);
      marker.getElement().dataset.vehicle = v.id;
    } else {
      entry.marker.setLatLng([v.position.lat, v.position.lon]);
    }
    const el = entry.marker.getElement();
    const p = entry.parts;
    for (const h of ["connected", "degraded", "lost"]) el.classList.toggle(`health-${h}`, h === health);
    el.classList.toggle("airborne", Boolean(v.in_air));
    el.dataset.x = x.toFixed(2);
    el.dataset.y = y.toFixed(2);
    p.halo.setAttribute("stroke", HEALTH_COLOURS[health] || "#94a3b8");
    p.body.setAttribute("fill", vehicleColour(v.id, this.order));
    p.body.setAttribute("transform", `rotate(${heading.toFixed(1)})`);
    p.label.textContent = health === "lost" ? `${v.id} LOST` : v.id;
    p.title.textContent = `${v.id} · ${health} · ${v.flight_mode} · heading ${heading.toFixed(0)}° · ` +
      `${v.alt_rel_m == null ? "?" : v.alt_rel_m.toFixed(1)} m`;
  }

  extendTrail(v) {
    const p = this.project(v.position.lon, v.position.lat);
    let trail = this.trails.get(v.id);
    if (!trail) {
      const line = L.polyline([], {
        renderer: this.renderers.trails,
        className: "trail",
        interactive: false,
        color: vehicleColour(v.id, this.order),
        weight: 2.5,
        opacity: 0.5,
        lineJoin: "round",
      }).addTo(this.groups.trails);
      trail = { metres: [], latlngs: [], line };
      this.trails.set(v.id, trail);
    }
    const last = trail.metres[trail.metres.length - 1];
    if (last && Math.hypot(p[0] - last[0], p[1] - last[1]) <= 0.3) return;
    trail.metres.push(p);
    trail.latlngs.push([v.position.lat, v.position.lon]);
    if (trail.metres.length > TRAIL_POINTS) {
      trail.metres.splice(0, trail.metres.length - TRAIL_POINTS);
      trail.latlngs.splice(0, trail.latlngs.length - TRAIL_POINTS);
    }
    trail.line.setLatLngs(trail.latlngs);
  }
}

/** The legend's height classes: swatch, label, how many of the scene's buildings. */
export function heightLegend(node, scene) {
  const counts = new Map();
  for (const h of buildingHeights(scene)) {
    const c = heightClass(h);
    counts.set(c.id, (counts.get(c.id) || 0) + 1);
  }
  node.replaceChildren(
    ...[...HEIGHT_CLASSES, UNKNOWN_HEIGHT].map((c) => {
      const row = document.createElement("div");
      row.className = "legend-row height-class";
      row.dataset.heightClass = c.id;
      const sw = document.createElement("span");
      sw.className = "sw";
      sw.style.background = c.fill;
      sw.style.border = `1px solid ${c.stroke}`;
      const label = document.createElement("span");
      label.textContent = c.label;
      if (c === UNKNOWN_HEIGHT) {
        label.title = scene.unknown_height_m == null
          ? "the planner lets them block every sight line"
          : `the planner assumes ${scene.unknown_height_m} m`;
        if (scene.unknown_height_m != null) label.textContent += ` (${scene.unknown_height_m} m assumed)`;
      }
      const count = document.createElement("span");
      count.className = "count";
      count.textContent = String(counts.get(c.id) || 0);
      row.append(sw, label, count);
      return row;
    }),
  );
}

/** A camera wedge as lat/lngs: apex, then its arc (compass heading, FOV degrees, reach m). */
function wedgeLatLngs(lon, lat, heading, fov, reach) {
  const mx = M_PER_DEG * Math.cos((lat * Math.PI) / 180);
  const steps = Math.max(2, Math.ceil(fov / 4));
  const out = [[lat, lon]];
  for (let i = 0; i <= steps; i += 1) {
    const a = ((heading - fov / 2 + (fov * i) / steps) * Math.PI) / 180;
    out.push([lat + (reach * Math.cos(a)) / M_PER_DEG, lon + (reach * Math.sin(a)) / mx]);
  }
  return out;
}
