// The dashboard: joins the API, the event stream, the map and the panel.
//
// State comes from the API (missions, scene, latest plan, fleet) when the page loads, when the
// event stream (re)connects and when the mission changes; between those, events keep it live:
// telemetry moves the drones, a plan event fetches that plan, the rest goes to the log.

import { api, ApiError, EventStream, getToken, setToken, takeTokenFromFragment } from "./api.js";
import { CommandLog } from "./commands.js";
import { heightLegend, MapView } from "./map.js";
import { Panel } from "./panel.js";
import { ReliefCard } from "./relief.js";
import { Sparkline } from "./sparkline.js";

const $ = (id) => document.getElementById(id);

const state = {
  role: null, // "observer" | "operator" once the event stream said hello
  missions: [],
  missionId: null,
  pinned: false, // the operator chose a mission: do not follow newer ones
  scene: null,
  plan: null,
  basemap: undefined, // the service's basemap setting once read: {url, ...} or null
  vehicles: [],
  tasks: {}, // vehicle id -> {text, level, title}: what it was last told to do
  syncs: 0,
  everUp: false,
};

const map = new MapView($("map"));
map.reserveRight = $("map").parentElement.querySelector(".legend").offsetWidth + 20;
const panel = new Panel({ onVehicleCommand: (vehicle, command) => vehicleCommand(vehicle, command) });

const realizedPlot = new Sparkline($("realized-plot"));
const reliefCard = new ReliefCard();

const commandLog = new CommandLog({
  body: $("command-rows"),
  count: $("commands-count"),
  older: $("commands-older"),
  onError: (err) => reportError("command log", err),
});

const COMMAND_WORDS = { hold: "Hold", return_to_launch: "Return to launch", land: "Land", resume: "Resume" };

// -- dialogs ------------------------------------------------------------------------------

function confirmAction(title, text, okLabel) {
  const dialog = $("confirm-dialog");
  $("confirm-title").textContent = title;
  $("confirm-text").textContent = text;
  $("confirm-ok").textContent = okLabel;
  const warning = $("confirm-warning");
  warning.hidden = state.role === "operator";
  warning.textContent = state.role
    ? `Signed in as ${state.role}: the service will refuse this without an operator token.`
    : "Not signed in: the service will refuse this without an operator token.";
  return new Promise((resolve) => {
    dialog.returnValue = "cancel";
    dialog.addEventListener("close", () => resolve(dialog.returnValue === "ok"), { once: true });
    dialog.showModal();
  });
}

function askToken(reason) {
  const dialog = $("token-dialog");
  if (dialog.open) return;
  $("token-reason").textContent =
    reason || "Paste a bearer token: observer to watch, operator to command the drones.";
  $("token-input").value = "";
  dialog.returnValue = "cancel";
  dialog.showModal();
}

$("token-dialog").addEventListener("close", () => {
  const dialog = $("token-dialog");
  const token = $("token-input").value.trim();
  $("token-input").value = "";
  if (dialog.returnValue === "ok" && token) {
    setToken(token);
    stream.restart();
  }
});
$("token-signout").addEventListener("click", () => {
  setToken("");
  $("token-dialog").close("cancel");
  showRole(null);
  stream.restart();
});
$("signin-button").addEventListener("click", () => askToken());

function showRole(role) {
  state.role = role;
  const badge = $("role-badge");
  badge.textContent = role ? role : "not signed in";
  badge.className = `pill ${role === "operator" ? "pill-operator" : role ? "pill-observer" : "pill-muted"}`;
  $("signin-button").textContent = role ? "Change token" : "Sign in";
  document.body.dataset.role = role || "none";
  $("controls-note").textContent =
    role === "operator" ? "each asks for confirmation" : "operator token required";
}

// -- loading state ------------------------------------------------------------------------

async function refresh(reason) {
  try {
    await loadConfig();
    const first = await api.missions();
    let missions = first.data;
    if (first.count > missions.length) {
      const rest = await api.missions(Math.max(0, first.count - 1000));
      missions = rest.data;
    }
    state.missions = missions;
    // the newest mission, unless the operator chose one that still exists
    if (!missions.some((m) => m.id === state.missionId)) state.pinned = false;
    if (!state.pinned) state.missionId = missions.length ? missions[missions.length - 1].id : null;
    renderMissionSelect();
    await loadFleet(); // first: the map fits the mission area and the drones
    await loadMission();
    state.syncs += 1;
    document.body.dataset.syncs = String(state.syncs);
    if (reason) panel.log("info", "sync", reason);
  } catch (err) {
    reportError("load", err);
  }
}

function renderMissionSelect() {
  const select = $("mission-select");
  const options = [...state.missions]
    .reverse()
    .map((m) => {
      const o = document.createElement("option");
      o.value = String(m.id);
      o.textContent = `#${m.id} ${m.name}`;
      return o;
    });
  select.replaceChildren(...options);
  if (state.missionId != null) select.value = String(state.missionId);
  select.parentElement.classList.toggle("single", state.missions.length <= 1);
  select.disabled = state.missions.length <= 1;
}

$("mission-select").addEventListener("change", async (e) => {
  state.missionId = Number(e.target.value);
  state.pinned = true;
  try {
    await loadMission();
  } catch (err) {
    reportError("mission", err);
  }
});

/** The dashboard's settings: the basemap (none by default: then no tile is ever requested). */
async function loadConfig() {
  const config = await api.config();
  const basemap = config.basemap || null;
  if (JSON.stringify(basemap) === JSON.stringify(state.basemap)) return;
  state.basemap = basemap;
  map.setBasemap(basemap);
  $("basemap-toggle").hidden = !basemap;
}

let tileErrors = 0;
map.onTileError = () => {
  tileErrors += 1;
  if (tileErrors === 1) panel.log("warn", "basemap", "a basemap tile did not load (tile server unreachable?)");
};

async function loadMission() {
  const id = state.missionId;
  $("map-empty").hidden = id != null;
  if (id == null) {
    state.scene = null;
    state.plan = null;
    panel.showMission(null);
    panel.showPlan(null);
    commandLog.show(null);
    reliefCard.show(null);
    return;
  }
  if (id !== commandLog.missionId) {
    commandLog.show(id);
    realizedPlot.clear();
    panel.showCoverage(null);
    reliefCard.show(null);
  } else commandLog.poke();
  loadReliefs();
  const [scene, plan] = await Promise.all([api.scene(id), latestPlanOrNull(id)]);
  if (id !== state.missionId) return;
  state.scene = scene;
  state.plan = plan;
  $("candidate-count").textContent = `(${scene.candidates.length})`;
  heightLegend($("height-classes"), scene);
  map.setScene(scene);
  map.setPlan(plan);
  panel.showMission(scene);
  panel.showPlan(plan);
}

/** The selected mission's relief schedule (null until its first plan). */
async function loadReliefs() {
  const id = state.missionId;
  if (id == null) return;
  try {
    const answer = await api.reliefs(id);
    if (id === state.missionId) reliefCard.show(answer.relief);
  } catch (err) {
    if (!(err instanceof ApiError && [401, 403].includes(err.status))) reportError("reliefs", err);
  }
}

/** "d3 relieves d1 at g0, launch 12:03:04 UTC", or the warning when the fleet is short. */
function reliefText(d) {
  const first = (d.orders || [])[0];
  const next = first
    ? `next: ${first.vehicle} ${first.relieves ? `relieves ${first.relieves}` : "fills"} at g${first.guard}, launch ${new Date(first.launch_at).toISOString().slice(11, 19)} UTC`
    : "no relief needed before the horizon";
  return d.message ? `${d.message} · ${next}` : `${d.guards_kept} of ${d.guards} guards kept · ${next}`;
}

async function latestPlanOrNull(id) {
  try {
    return await api.latestPlan(id);
  } catch (err) {
    if (err instanceof ApiError && err.status === 404) return null;
    throw err;
  }
}

async function loadFleet() {
  const fleet = await api.fleet();
  showVehicles(fleet.data);
}

function showVehicles(vehicles) {
  state.vehicles = vehicles;
  map.setVehicles(vehicles);
  panel.showVehicles(vehicles, state.scene ? state.scene.vehicles : vehicles.map((v) => v.id), state.tasks);
}

function setTask(vehicle, text, level, title = "") {
  state.tasks[vehicle] = { text, level, title };
  panel.showVehicles(state.vehicles, state.scene ? state.scene.vehicles : state.vehicles.map((v) => v.id), state.tasks);
}

let planFetch = null;
let planAgain = false;

/** Fetch the selected mission's latest plan (one request at a time, the newest wins). */
async function fetchPlan() {
  if (planFetch) {
    planAgain = true;
    return;
  }
  const id = state.missionId;
  planFetch = latestPlanOrNull(id);
  try {
    const plan = await planFetch;
    if (id === state.missionId && plan) {
      const previous = state.plan;
      state.plan = plan;
      if (!previous || previous.properties.seq !== plan.properties.seq) {
        const line = plan.features
          .filter((f) => f.properties.kind === "route_point")
          .map((f) => f.geometry.coordinates.slice(0, 2));
        if (line.length > 1) map.addRouteHistory(line);
      }
      map.setPlan(plan);
      panel.showPlan(plan);
      planSeenAt = Date.now();
      tick();
    }
  } catch (err) {
    reportError("plan", err);
  } finally {
    planFetch = null;
    if (planAgain) {
      planAgain = false;
      fetchPlan();
    }
  }
}

// -- events -------------------------------------------------------------------------------

function forOtherMission(event) {
  return event.mission != null && state.missionId != null && event.mission !== state.missionId;
}

/** "d1: goto refused by ..." -> "goto refused by ..." when the line names the vehicle already. */
function withoutVehicle(text, vehicle) {
  const prefix = `${vehicle}: `;
  return text && text.startsWith(prefix) ? text.slice(prefix.length) : text;
}

/** "VehicleLost" -> "vehicle lost". */
function words(camel) {
  return camel.replace(/([a-z])([A-Z])/g, "$1 $2").toLowerCase();
}

function resultText(r) {
  const what = r.command === "return_to_launch" ? "RTL" : r.command;
  return r.ok ? `${r.vehicle} ${what} ok` : `${r.vehicle} ${what}: ${r.error_type || "failed"} — ${withoutVehicle(r.error || "", r.vehicle)}`;
}

// events after which the selected mission's command log has new rows
const COMMAND_EVENTS = new Set(["plan", "dispatch", "dispatch_vehicle", "command_refused", "replan", "takeover"]);

function onEvent(event) {
  const d = event.data || {};
  if (COMMAND_EVENTS.has(event.type) && !forOtherMission(event)) commandLog.poke();
  switch (event.type) {
    case "telemetry":
      showVehicles(d.vehicles || []);
      return;
    case "coverage":
      if (forOtherMission(event) || event.mission == null) return;
      panel.showCoverage(d);
      if (d.current) realizedPlot.add(d.current.at, d.current.realized_min, d.current.planned_min);
      return;
    case "relief":
      if (forOtherMission(event) || event.mission == null) return;
      reliefCard.show(d);
      panel.log(d.short || d.error ? "warn" : "info", "relief", reliefText(d), event.at);
      return;
    case "plan":
      if (!state.missions.some((m) => m.id === event.mission)) {
        refresh(`new mission #${event.mission}`);
        return;
      }
      if (forOtherMission(event)) return;
      panel.log(
        "info",
        "plan",
        `seq ${d.seq}${d.revision ? ` r${d.revision}` : ""} (${d.trigger}): ${d.robots} guards, ` +
          `min ${Number(d.min_coverage).toFixed(3)} / bound ${d.upper_bound == null ? "—" : Number(d.upper_bound).toFixed(3)}, ` +
          `${Number(d.compute_ms).toFixed(0)} ms`,
        event.at,
      );
      fetchPlan();
      return;
    case "dispatch": {
      if (forOtherMission(event)) return;
      const results = d.results || [];
      const failed = results.filter((r) => !r.ok);
      const level = failed.length === 0 ? "ok" : failed.every((r) => r.error_type === "Pending") ? "info" : "warn";
      const each = results.map((r) => `${r.vehicle} ${r.ok ? "ok" : words(r.error_type || "failed")}`);
      const why = failed.filter((r) => r.error_type !== "Pending").map(resultText);
      const tail = (each.length ? ` · ${each.join(", ")}` : "") + (why.length ? ` · ${why.join(" · ")}` : "");
      panel.log(level, "dispatch", `seq ${d.seq}: ${d.accepted} of ${d.total} accepted${tail}`, event.at);
      for (const r of results) {
        if (r.ok) setTask(r.vehicle, `to guard · ${d.seq}`, "info");
        else if (r.error_type === "Pending") setTask(r.vehicle, "waiting", "warn", r.error || "");
        else setTask(r.vehicle, words(r.error_type || "failed"), "error", r.error || "");
      }
      return;
    }
    case "dispatch_vehicle": {
      if (forOtherMission(event)) return;
      const r = d.result;
      const why = r ? `: ${withoutVehicle(r.error || r.error_type, event.vehicle)}` : "";
      const text = d.status === "arrived" ? `${event.vehicle} on station (seq ${d.seq})` : `${event.vehicle} ${d.status} (seq ${d.seq})${why}`;
      panel.log(d.status === "arrived" ? "ok" : "warn", "vehicle", text, event.at);
      if (d.status === "arrived") setTask(event.vehicle, `on station · ${d.seq}`, "ok");
      else setTask(event.vehicle, d.status, "error", why.slice(2));
      return;
    }
    case "command_refused":
      panel.log("error", "refused", `${event.vehicle} ${d.command} refused: ${withoutVehicle(d.error || d.error_type, event.vehicle)}`, event.at);
      return;
    case "health": {
      const level = d.current === "lost" ? "error" : d.current === "degraded" ? "warn" : "ok";
      const word = d.current === "lost" ? "LOST" : d.previous === "lost" ? "back" : d.current;
      panel.log(level, "health", `${event.vehicle} ${word}${d.reason ? ` — ${d.reason}` : ""}`, event.at);
      return;
    }
    case "replan":
      if (forOtherMission(event)) return;
      panel.log(
        d.ok ? "info" : "error",
        "replan",
        d.ok
          ? `after ${d.cause}: ${d.robots} guards (${(d.vehicles || []).join(", ")})${d.dispatched ? ", dispatched" : ""}`
          : `after ${d.cause} failed: ${d.error}; vehicles hold`,
        event.at,
      );
      return;
    case "takeover":
      panel.log("error", "takeover", `${event.vehicle} taken over — ${d.reason}; the service leaves it alone until Resume`, event.at);
      setTask(event.vehicle, "taken over", "error", d.reason || "");
      return;
    case "statustext":
      panel.log(d.severity <= 3 ? "error" : d.severity <= 4 ? "warn" : "info", "vehicle", `${event.vehicle}: ${d.text}`, event.at);
      return;
    case "planner_error":
      if (forOtherMission(event)) return;
      panel.log("error", "planner", `${d.stage ? `${d.stage}: ` : ""}${d.error}`, event.at);
      return;
    default:
      panel.log("info", event.type, JSON.stringify(d).slice(0, 200), event.at);
  }
}

function setLink(kind, text) {
  const pill = $("link-status");
  pill.className = `pill pill-link-${kind}`;
  pill.textContent = text;
  document.body.classList.toggle("stale", kind === "down");
}

const stream = new EventStream({
  onOpen(hello) {
    const wasDown = !$("banner").hidden;
    $("banner").hidden = true;
    setLink("up", "live");
    showRole(hello.role);
    const first = !state.everUp;
    state.everUp = true;
    refresh(first ? null : wasDown ? "reconnected: state re-fetched" : "state re-fetched");
  },
  onEvent,
  onDown({ wasUp, attempt, delayMs }) {
    setLink("down", "offline");
    $("banner").hidden = false;
    $("banner-title").textContent = state.everUp
      ? "Connection to the service lost."
      : "Cannot reach the service.";
    $("banner-text").textContent = `Reconnecting in ${(delayMs / 1000).toFixed(1)} s (attempt ${attempt})…`;
    if (wasUp) panel.log("error", "link", "event stream lost; reconnecting");
  },
  onAuthError(reason) {
    setLink("auth", "no access");
    showRole(null);
    askToken(getToken() ? `The service refused this token: ${reason}` : "Sign in to watch the mission.");
  },
});
$("banner-retry").addEventListener("click", () => stream.restart());

// -- controls -----------------------------------------------------------------------------

function reportError(what, err) {
  if (err instanceof ApiError) {
    if (err.status === 401 || err.status === 403) {
      panel.log("error", "refused", `${what} refused (${err.status} ${err.error}): ${err.reason}`);
      askToken(`Operator token required: ${err.reason}`);
    } else {
      panel.log("error", what, `${err.status} ${err.error}: ${err.reason}`);
    }
  } else {
    panel.log("error", what, String(err));
  }
}

async function dispatchPlan() {
  const id = state.missionId;
  const label = id == null ? "the plan" : `mission #${id}'s latest plan (seq ${state.plan ? state.plan.properties.seq : "—"})`;
  if (!(await confirmAction("Dispatch", `Send ${label} to its vehicles? They take off if on the ground.`, "Dispatch"))) return;
  if (id == null) {
    panel.log("warn", "dispatch", "no mission to dispatch");
    return;
  }
  try {
    const answer = await api.dispatch(id);
    panel.log(answer.accepted === answer.total ? "ok" : "warn", "command", `dispatch seq ${answer.seq}: ${answer.accepted} of ${answer.total} accepted`);
  } catch (err) {
    reportError("dispatch", err);
  }
}

async function commandAll(command) {
  const word = COMMAND_WORDS[command];
  const ids = (state.scene ? state.scene.vehicles : state.vehicles.map((v) => v.id)).filter(
    (id) => !state.vehicles.length || state.vehicles.some((v) => v.id === id),
  );
  const text = ids.length ? `${word}: ${ids.join(", ")} (${ids.length} vehicles)?` : `${word}: every vehicle of the fleet?`;
  if (!(await confirmAction(`${word} all`, text, `${word} all`))) return;
  let targets = ids;
  try {
    if (!targets.length) targets = (await api.fleet()).data.map((v) => v.id);
  } catch (err) {
    reportError(`${word} all`, err);
    return;
  }
  const settled = await Promise.allSettled(targets.map((id) => api.command(id, command)));
  const denied = settled.find((s) => s.status === "rejected" && s.reason instanceof ApiError && [401, 403].includes(s.reason.status));
  if (denied) {
    reportError(`${word} all`, denied.reason);
    return;
  }
  settled.forEach((s, i) => {
    if (s.status === "fulfilled") commandDone(s.value);
    else reportError(`${word} ${targets[i]}`, s.reason);
  });
}

function commandDone(result) {
  commandLog.poke();
  panel.log(result.ok ? "ok" : "error", "command", resultText(result));
  if (result.ok && result.command === "resume") setTask(result.vehicle, "resumed", "ok", "back under the planner");
  else if (result.ok) setTask(result.vehicle, result.command === "return_to_launch" ? "RTL" : result.command, "warn", "manual command");
}

async function vehicleCommand(vehicle, command) {
  const word = COMMAND_WORDS[command];
  const effect = command === "resume"
    ? "It goes back to the planner and the mission re-plans with it."
    : "It leaves its dispatch and stays out of plans until resumed.";
  if (!(await confirmAction(`${word} ${vehicle}`, `${word}: ${vehicle}? ${effect}`, word))) return;
  try {
    commandDone(await api.command(vehicle, command));
  } catch (err) {
    reportError(`${word} ${vehicle}`, err);
  }
}

$("btn-dispatch").addEventListener("click", () => dispatchPlan());
$("btn-hold-all").addEventListener("click", () => commandAll("hold"));
$("btn-rtl-all").addEventListener("click", () => commandAll("return_to_launch"));

// -- legend -------------------------------------------------------------------------------

$("legend-toggle").addEventListener("click", () => {
  const legend = $("legend-toggle").parentElement;
  const collapsed = legend.classList.toggle("collapsed");
  $("legend-toggle").setAttribute("aria-expanded", String(!collapsed));
  $("legend-toggle").textContent = collapsed ? "Legend ▸" : "Legend ▾";
});

// -- map tools ----------------------------------------------------------------------------

$("zoom-in").addEventListener("click", () => map.zoomIn());
$("zoom-out").addEventListener("click", () => map.zoomOut());
$("zoom-fit").addEventListener("click", () => map.fit());
for (const name of ["buildings", "candidates", "wedges", "paths", "trails", "basemap"]) {
  const box = $(`toggle-${name}`);
  box.addEventListener("change", () => map.setShow(name, box.checked));
  map.setShow(name, box.checked);
}

// -- clock and plan age ---------------------------------------------------------------------

let planSeenAt = null;

function tick() {
  reliefCard.tick();
  $("clock").textContent = `${new Date().toISOString().slice(11, 19)} UTC`;
  const age = $("plan-age");
  if (age) age.textContent = planSeenAt ? ` · ${Math.round((Date.now() - planSeenAt) / 1000)} s ago` : "";
}
setInterval(tick, 1000);
// the schedule's events come when it changes materially; its times drift in between
setInterval(() => {
  if (state.role && state.missionId != null) loadReliefs();
}, 10_000);

// -- start --------------------------------------------------------------------------------

takeTokenFromFragment();
showRole(null);
tick();
stream.start();
