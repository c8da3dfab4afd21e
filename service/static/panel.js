// The side panel: mission figures, the vehicle table with its per-vehicle controls, the log.

import { HEALTH_COLOURS, vehicleColour } from "./map.js";

const MAX_LOG = 300;
// Entries searched for a repeat of a new line.
const RECENT = 12;

function $(id) {
  return document.getElementById(id);
}

function h(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") node.className = v;
    else if (k === "style") for (const [p, val] of Object.entries(v)) node.style.setProperty(p, val);
    else if (k.startsWith("data-")) node.setAttribute(k, v);
    else node[k] = v;
  }
  for (const child of children) {
    if (child != null) node.append(child);
  }
  return node;
}

function fmt(value, digits = 3) {
  return value == null || Number.isNaN(value) ? "—" : Number(value).toFixed(digits);
}

function clock(at) {
  const d = at ? new Date(at) : new Date();
  return d.toLocaleTimeString([], { hour12: false });
}

export class Panel {
  constructor({ onVehicleCommand }) {
    this.onVehicleCommand = onVehicleCommand;
    this.entries = 0;
  }

  showMission(scene) {
    $("mission-name").textContent = scene ? `#${scene.mission} · ${scene.name}` : "no mission";
  }

  showPlan(plan) {
    if (!plan) {
      for (const id of ["stat-seq", "stat-min", "stat-bound", "stat-compute"]) $(id).textContent = "—";
      $("bound-fill").style.width = "0%";
      $("plan-meta").textContent = "no plan yet";
      return;
    }
    const p = plan.properties;
    $("stat-seq").textContent = p.revision ? `${p.seq} · r${p.revision}` : `${p.seq}`;
    $("stat-min").textContent = fmt(p.min_coverage);
    $("stat-bound").textContent = fmt(p.upper_bound);
    $("stat-compute").textContent = `${fmt(p.compute_ms, 0)} ms`;
    const ratio = p.upper_bound ? Math.min(1, p.min_coverage / p.upper_bound) : 0;
    $("bound-fill").style.width = `${(100 * ratio).toFixed(1)}%`;
    const gap = p.upper_bound ? ` · ${(100 * ratio).toFixed(0)}% of the bound` : "";
    $("plan-meta").replaceChildren(
      `${p.robots} guards · trigger ${p.trigger}${gap}`,
      h("span", { id: "plan-age" }),
    );
  }

  /** The latest realized coverage sample ({current, observed_s, below_plan_s, unseen_s}). */
  showCoverage(state) {
    const value = $("stat-realized");
    const cur = state && state.current;
    if (!cur) {
      value.textContent = "—";
      value.className = "realized-value";
      $("realized-meta").textContent = "";
      return;
    }
    value.textContent = fmt(cur.realized_min);
    const below = cur.realized_min < 0.98 * cur.planned_min;
    value.className = `realized-value ${below ? "below" : "ok"}`;
    const pct = cur.ratio == null ? "" : `${(100 * cur.ratio).toFixed(0)}% of the plan`;
    const share = state.observed_s > 0 ? ` · below plan ${(100 * state.below_plan_s / state.observed_s).toFixed(1)}% of the time` : "";
    const unseen = cur.unseen_points ? ` · ${cur.unseen_points} point${cur.unseen_points === 1 ? "" : "s"} unseen` : "";
    $("realized-meta").textContent = `${pct}${share}${unseen}`;
  }

  /** `tasks`: per vehicle what it was last told, {text, level} (from dispatches and commands). */
  showVehicles(vehicles, order, tasks = {}) {
    const body = $("vehicle-rows");
    const rows = vehicles.map((v) => {
      const health = v.health || "lost";
      const battery = v.battery_percent == null ? "—" : `${v.battery_percent.toFixed(0)}%`;
      const low = v.battery_percent != null && v.battery_percent < 25;
      const buttons = h(
        "td",
        { class: "row-actions" },
        ...[
          ["hold", "Hold"],
          ["return_to_launch", "RTL"],
          ["land", "Land"],
          ["resume", "Resume"],
        ].map(([command, label]) =>
          h("button", {
            class: "btn btn-small",
            type: "button",
            textContent: label,
            title: `${label} ${v.id}`,
            "data-command": command,
            "data-vehicle": v.id,
            onclick: () => this.onVehicleCommand(v.id, command),
          }),
        ),
      );
      return h(
        "tr",
        { "data-vehicle": v.id, class: `health-${health}` },
        h("td", { title: v.id }, h("span", { class: "chip", style: { background: vehicleColour(v.id, order) } }), v.id),
        h("td", {}, h("span", { class: `pill pill-${health}`, textContent: health, style: { "--c": HEALTH_COLOURS[health] } })),
        h("td", {
          class: v.control === "taken_over" ? "mode taken-over" : "mode",
          textContent: v.flight_mode || "unknown",
          title: v.control === "taken_over" ? `taken over: ${v.control_reason || ""}` : v.control || "",
        }),
        h("td", { class: low ? "battery low" : "battery", textContent: battery }),
        h("td", { class: "alt", textContent: v.alt_rel_m == null ? "—" : `${v.alt_rel_m.toFixed(0)} m` }),
        h("td", {
          class: `task task-${(tasks[v.id] && tasks[v.id].level) || "none"}`,
          textContent: (tasks[v.id] && tasks[v.id].text) || "—",
          title: (tasks[v.id] && tasks[v.id].title) || "",
        }),
        buttons,
      );
    });
    body.replaceChildren(...rows);
    const counts = { connected: 0, degraded: 0, lost: 0 };
    for (const v of vehicles) counts[v.health] = (counts[v.health] || 0) + 1;
    $("fleet-summary").textContent =
      `${vehicles.length} vehicles · ${counts.connected} ok` +
      (counts.degraded ? ` · ${counts.degraded} degraded` : "") +
      (counts.lost ? ` · ${counts.lost} lost` : "") +
      (vehicles.some((v) => v.control === "taken_over")
        ? ` · ${vehicles.filter((v) => v.control === "taken_over").length} taken over`
        : "");
  }

  /** Add a line to the event log; level is info, ok, warn or error. */
  log(level, kind, text, at) {
    const list = $("event-log");
    // the same line again among the last few (a refusal repeated by a retrying pilot):
    // count it and bring it to the top instead of flooding the log
    const recent = [...list.children].slice(0, RECENT);
    const same = recent.find((li) => li.dataset.kind === kind && li.dataset.text === text);
    if (same) {
      const n = Number(same.dataset.repeat || "1") + 1;
      same.dataset.repeat = String(n);
      same.querySelector("time").textContent = clock(at);
      same.querySelector(".log-repeat").textContent = `×${n}`;
      list.prepend(same);
      return;
    }
    const item = h(
      "li",
      { class: `log-${level}`, "data-kind": kind },
      h("time", { textContent: clock(at) }),
      h("span", { class: "log-kind", textContent: kind }),
      h("span", { class: "log-text", title: text }, h("span", { textContent: text }), h("span", { class: "log-repeat" })),
    );
    item.dataset.text = text;
    list.prepend(item);
    while (list.children.length > MAX_LOG) list.lastElementChild.remove();
    this.entries += 1;
    $("log-count").textContent = `${this.entries} entries`;
  }
}
