// The Relief card: each vehicle's usable time to its landing reserve and the relief schedule
// (who relieves whom, when), from GET /v1/missions/{id}/reliefs and the `relief` events.
// The service recomputes the schedule every couple of seconds; between answers the card counts
// the airborne vehicles' time down itself. For a mission with auto-dispatch the service flies
// the reliefs (service/relief_flights.py); otherwise the schedule is the operator's to fly.

const AIRBORNE = new Set(["on_station", "flying_out", "standby", "returning"]);
const STATE_WORDS = {
  on_station: "on station",
  flying_out: "flying out",
  standby: "standby",
  ready: "ready",
  returning: "returning",
  swapping: "swapping",
  unavailable: "unavailable",
};
// Rows of the schedule shown: the next rotation or two; the API has the rest.
const MAX_ORDERS = 6;
// Under this much left an airborne vehicle's time is shown as urgent.
const URGENT_S = 120;

function $(id) {
  return document.getElementById(id);
}

function cell(text, className = "", title = "") {
  const td = document.createElement("td");
  td.textContent = text;
  if (className) td.className = className;
  if (title) td.title = title;
  return td;
}

/** 754 -> "12:34"; 4000 -> "1:06:40". */
export function duration(seconds) {
  if (seconds == null || Number.isNaN(seconds)) return "—";
  const s = Math.max(0, Math.round(seconds));
  const h = Math.floor(s / 3600);
  const m = Math.floor((s % 3600) / 60);
  const sec = String(s % 60).padStart(2, "0");
  return h ? `${h}:${String(m).padStart(2, "0")}:${sec}` : `${m}:${sec}`;
}

function utc(iso) {
  return iso ? new Date(iso).toISOString().slice(11, 19) : "—";
}

export class ReliefCard {
  constructor() {
    this.relief = null;
    this.shownAt = 0; // Date.now() when this.relief arrived
  }

  /** A ReliefPublic (or null: none yet). */
  show(relief) {
    this.relief = relief;
    this.shownAt = Date.now();
    const warning = $("relief-warning");
    const card = $("relief-card");
    if (!relief) {
      $("relief-summary").textContent = "no schedule yet";
      warning.hidden = true;
      card.dataset.short = "false";
      $("relief-vehicle-rows").replaceChildren();
      $("relief-order-rows").replaceChildren();
      return;
    }
    card.dataset.short = String(relief.short);
    card.dataset.flown = String(relief.flown);
    // a plan with fewer guards than the mission's robots: the fleet was short when it planned
    const fewer = relief.guards < relief.robots
      ? `planning with ${relief.guards} of ${relief.robots} guards: not enough vehicles can fly`
      : "";
    warning.hidden = !relief.short && !relief.error && !fewer;
    warning.textContent = [fewer, relief.message || relief.error || ""].filter(Boolean).join(" · ");
    $("relief-mode").textContent = relief.flown
      ? "reliefs flown by the service"
      : "schedule shown: the reliefs are the operator's to fly (no auto-dispatch)";
    $("relief-summary").textContent =
      `${relief.guards_kept} of ${relief.guards} guards kept · ${relief.orders_total} reliefs to ${utc(relief.until)} UTC`;
    this.renderOrders();
    this.tick();
  }

  renderOrders() {
    const relief = this.relief;
    const rows = relief.orders.slice(0, MAX_ORDERS).map((o) => {
      const tr = document.createElement("tr");
      tr.dataset.vehicle = o.vehicle;
      tr.dataset.relieves = o.relieves || "";
      if (o.late) tr.className = "late";
      tr.append(
        cell(utc(o.launch_at), "when", `launch ${o.launch_at}`),
        cell(`g${o.guard}`, "guard"),
        cell(o.vehicle, "vehicle", o.from_standby ? "from standby" : "from the ground"),
        cell(o.relieves || "(empty)", "relieves", o.relieves ? `leaves by ${utc(o.leave_by)} UTC` : "nobody holds the guard"),
        cell(utc(o.arrival_at), "when", o.late ? "late: the guard is uncovered a while" : `margin ${Math.round(o.margin_s)} s`),
      );
      return tr;
    });
    if (!rows.length) {
      const tr = document.createElement("tr");
      const td = cell(relief.error ? "—" : "no relief needed before the horizon", "muted");
      td.colSpan = 5;
      tr.append(td);
      rows.push(tr);
    }
    $("relief-order-rows").replaceChildren(...rows);
  }

  /** Once a second: the airborne vehicles' time left, counted down since the answer. */
  tick() {
    const relief = this.relief;
    if (!relief) return;
    const elapsed = (Date.now() - this.shownAt) / 1000;
    const rows = relief.vehicles.map((v) => {
      const flying = AIRBORNE.has(v.state);
      const left = v.remaining_s == null ? null : flying ? v.remaining_s - elapsed : v.remaining_s;
      const tr = document.createElement("tr");
      tr.dataset.vehicle = v.vehicle;
      tr.dataset.state = v.state;
      const urgent = flying && left != null && left < URGENT_S;
      tr.append(
        cell(v.vehicle, "vehicle"),
        cell(STATE_WORDS[v.state] || v.state, `state state-${v.state}`, v.note || (v.guard != null ? `guard ${v.guard}` : "")),
        cell(duration(left), urgent ? "left urgent" : "left",
          `to the ${v.reserve_percent}% landing reserve (${v.remaining_source})` +
          (v.leave_by ? ` · leaves its guard by ${utc(v.leave_by)} UTC` : "")),
        cell(v.battery_percent == null ? "—" : `${v.battery_percent.toFixed(0)}%`, "batt"),
      );
      return tr;
    });
    $("relief-vehicle-rows").replaceChildren(...rows);
  }
}
