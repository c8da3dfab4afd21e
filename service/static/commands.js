// The command log card: what the service sent to the mission's vehicles, and who asked.
//
// Shows the newest page of GET /v1/missions/{id}/commands; "Older" pages back with the
// answer's cursor. Refreshed when the mission changes and, at most once a second, after an
// event that means new rows (a plan, a dispatch, a refusal, an operator command).

import { api } from "./api.js";

const PAGE = 25;
const MIN_INTERVAL_MS = 1000;

function cell(text, cls = "", title = "") {
  const td = document.createElement("td");
  td.textContent = text;
  if (cls) td.className = cls;
  if (title) td.title = title;
  return td;
}

function when(at) {
  return at ? new Date(at).toISOString().slice(11, 19) : "—";
}

function what(row) {
  const p = row.payload || {};
  if (row.command === "goto" && p.alt_amsl_m != null) return `goto${p.final ? " (guard)" : ""} ${Number(p.alt_amsl_m).toFixed(0)} m AMSL`;
  if (row.command === "turn" && p.yaw_deg != null) return `turn ${Number(p.yaw_deg).toFixed(0)}°${p.why === "on_station" ? " (guard)" : " (on the way)"}`;
  if (row.command === "takeoff" && p.alt_rel_m != null) return `takeoff ${Number(p.alt_rel_m).toFixed(0)} m`;
  return row.command === "return_to_launch" ? "RTL" : row.command;
}

export class CommandLog {
  constructor({ body, count, older, onError }) {
    this.body = body;
    this.count = count;
    this.older = older;
    this.onError = onError;
    this.missionId = null;
    this.rows = [];
    this.next = null;
    this.lastLoad = 0;
    this.timer = null;
    this.loading = null;
    older.addEventListener("click", () => this.loadOlder());
  }

  /** Show mission `id` (null: none) from its newest rows. */
  show(id) {
    this.missionId = id;
    this.rows = [];
    this.next = null;
    this.render(0);
    if (id != null) this.reload();
  }

  /** New rows may exist: reload the newest page, at most once per MIN_INTERVAL_MS. */
  poke() {
    if (this.missionId == null || this.timer) return;
    const wait = Math.max(0, this.lastLoad + MIN_INTERVAL_MS - Date.now());
    this.timer = setTimeout(() => {
      this.timer = null;
      this.reload();
    }, wait);
  }

  async reload() {
    const id = this.missionId;
    if (id == null || this.loading) return;
    this.lastLoad = Date.now();
    this.loading = api.commands(id, { order: "desc", limit: PAGE });
    try {
      const page = await this.loading;
      if (id !== this.missionId) return;
      // keep the older rows the operator paged to, below the fresh newest page
      const fresh = new Set(page.data.map((r) => r.id));
      const oldest = page.data.length ? page.data[page.data.length - 1].id : Infinity;
      const kept = this.rows.filter((r) => !fresh.has(r.id) && r.id < oldest);
      this.rows = [...page.data, ...kept];
      if (!kept.length) this.next = page.next;
      this.render(page.count);
    } catch (err) {
      this.onError(err);
    } finally {
      this.loading = null;
    }
  }

  async loadOlder() {
    const id = this.missionId;
    if (id == null || this.next == null) return;
    try {
      const page = await api.commands(id, { order: "desc", before: this.next, limit: PAGE });
      if (id !== this.missionId) return;
      this.rows = [...this.rows, ...page.data];
      this.next = page.next;
      this.render(page.count);
    } catch (err) {
      this.onError(err);
    }
  }

  render(total) {
    const rows = this.rows.map((r) => {
      const tr = document.createElement("tr");
      tr.dataset.command = String(r.id);
      const result = r.result || "pending";
      tr.append(
        cell(when(r.sent_at), "when", r.sent_at || ""),
        cell(r.vehicle, "vehicle"),
        cell(what(r), "what", JSON.stringify(r.payload)),
        cell(result, `result result-${result}`, r.error || ""),
        cell(r.actor || "—", "actor", r.actor ? `asked by ${r.actor}` : "recorded before names were logged"),
      );
      return tr;
    });
    this.body.replaceChildren(...rows);
    this.count.textContent = this.missionId == null ? "" : `${this.rows.length} of ${total}`;
    this.older.hidden = this.next == null;
  }
}
