// GeminiPainter operator page: fleet, queue, failures and today's numbers, behind the admin key.
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const KEY_STORE = "painter-admin-key";
  let key = sessionStorage.getItem(KEY_STORE) || "";
  let timer = null;
  let busy = false;

  // Stroke numbers the operator typed, by job: the table is rebuilt on every refresh.
  const typed = new Map();

  function headers(extra) {
    // No key at all when none was given: a service without an admin key answers this
    // machine's own page without one.
    return Object.assign(key ? { Authorization: "Bearer " + key } : {}, extra || {});
  }

  async function api(method, path, body) {
    const init = { method, headers: headers(body ? { "Content-Type": "application/json" } : {}) };
    if (body) init.body = JSON.stringify(body);
    const resp = await fetch(path, init);
    let data = null;
    if (resp.status !== 204) {
      try { data = await resp.json(); } catch (_) { data = null; }
    }
    if (resp.status === 401 || resp.status === 403) {
      const why = data && data.error && data.error.message;
      // Without a key there was nothing to refuse: the service's reason is the message.
      const e = new Error(key
        ? "The admin key was refused." + (why ? " (" + why + ")" : "")
        : (why || "The service asks for the admin key."));
      e.auth = true;
      throw e;
    }
    if (!resp.ok) {
      throw new Error((data && data.error && data.error.message) || ("The service answered " + resp.status + "."));
    }
    return data;
  }

  function el(tag, attrs, ...children) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (v == null || v === false) continue;
      if (k === "class") e.className = v;
      else if (k === "text") e.textContent = v;
      else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
      else e.setAttribute(k, v === true ? "" : v);
    }
    for (const c of children) if (c != null) e.append(c);
    return e;
  }

  function ago(iso) {
    if (!iso) return "—";
    const s = Math.max(0, (Date.now() - Date.parse(iso)) / 1000);
    return duration(s) + " ago";
  }

  function duration(s) {
    if (s == null) return "—";
    s = Math.round(s);
    if (s < 60) return s + " s";
    if (s < 3600) return Math.floor(s / 60) + " min " + (s % 60) + " s";
    return Math.floor(s / 3600) + " h " + Math.floor((s % 3600) / 60) + " min";
  }

  function ms(v) {
    if (v == null) return "—";
    return v >= 1000 ? (v / 1000).toFixed(1) + " s" : Math.round(v) + " ms";
  }

  function jobLink(id) {
    return id ? el("a", { href: "/jobs/" + encodeURIComponent(id), text: id.slice(-12), title: id }) : "—";
  }

  function pill(state) {
    return el("span", { class: "pill " + state, text: state });
  }

  function banner(text) {
    $("banner").textContent = text || "";
    $("banner").hidden = !text;
  }

  // The local midnight, so "today" is the venue's day.
  function since() {
    const d = new Date();
    d.setHours(0, 0, 0, 0);
    return d.toISOString();
  }

  async function act(button, what, fn) {
    button.disabled = true;
    try {
      await fn();
      banner("");
      await refresh();
    } catch (e) {
      if (e.auth) return showLogin(e.message);
      banner(what + ": " + e.message);
    } finally {
      button.disabled = false;
    }
  }

  // The robot's last test pattern: its progress, and once ended a button that fetches the
  // drawing with the key (an <img src> could not send it).
  const testImages = new Map(); // test id → object URL, kept across the table's refreshes
  function testCell(r) {
    const t = r.test;
    if (!t) return null;
    const shown = testImages.get(t.id);
    const line = t.state === "drawing"
      ? "test pattern: " + t.strokes_done + "/" + t.strokes_total + " strokes"
      : "test pattern " + t.state + (t.error ? ": " + t.error : "");
    const box = el("div", { class: "muted test-pattern", text: line });
    const picture = (url) => el("img", { class: "test-drawing", alt: "What " + r.id + " drew of the test pattern", src: url });
    if (shown) {
      box.append(" ", picture(shown));
    } else if (t.state !== "drawing") {
      const view = el("button", { type: "button", class: "small", text: "View", "aria-label": "View the test pattern of " + r.id });
      view.addEventListener("click", async () => {
        try {
          const resp = await fetch("/v1/robots/" + encodeURIComponent(r.id) + "/test.png", { headers: headers() });
          if (!resp.ok) throw new Error("The service answered " + resp.status + ".");
          const url = URL.createObjectURL(await resp.blob());
          testImages.set(t.id, url);
          box.replaceChildren(line, " ", picture(url));
        } catch (e) {
          banner("Test pattern of " + r.id + ": " + e.message);
        }
      });
      box.append(" ", view);
    }
    return box;
  }

  function renderFleet(robots, byRobot, paused) {
    const body = $("fleet").querySelector("tbody");
    body.replaceChildren(...robots.map((r) => {
      const actions = el("td", {});
      if (r.sheet_used && r.state !== "drawing" && r.state !== "busy") {
        // Only once the drawing is off the board and fresh paper is on: the next job is drawn
        // on whatever is there.
        const b = el("button", { type: "button", class: "small", text: "Fresh sheet on", "aria-label": "Fresh sheet on " + r.id });
        b.addEventListener("click", () => act(b, "Fresh sheet on " + r.id, () => api("POST", "/v1/robots/" + encodeURIComponent(r.id) + "/sheet")));
        actions.append(b, " ");
      }
      if (r.state === "idle") {
        const b = el("button", { type: "button", class: "small", text: "Test pattern", "aria-label": "Test pattern on " + r.id });
        b.addEventListener("click", () => act(b, "Test pattern on " + r.id, () => api("POST", "/v1/robots/" + encodeURIComponent(r.id) + "/test")));
        actions.append(b, " ");
      }
      if (r.state === "fault" || r.state === "unhealthy") {
        const b = el("button", { type: "button", class: "small", text: "Reset", "aria-label": "Reset " + r.id });
        b.addEventListener("click", () => act(b, "Reset " + r.id, () => api("POST", "/v1/robots/" + encodeURIComponent(r.id) + "/reset")));
        actions.append(b, " ");
      }
      const rm = el("button", { type: "button", class: "small danger", text: "Remove", "aria-label": "Remove " + r.id });
      rm.addEventListener("click", () => {
        if (!window.confirm("Remove robot " + r.id + "?")) return;
        act(rm, "Remove " + r.id, () => api("DELETE", "/v1/robots/" + encodeURIComponent(r.id)));
      });
      actions.append(rm);
      const health = r.healthy
        ? "answering, seen " + ago(r.last_seen_at)
        : (r.last_seen_at ? "no answer since " + ago(r.last_seen_at) : "never answered");
      const calib = r.calibration_source || (r.calibrated == null ? "—" : (r.calibrated ? "calibrated" : "default board"));
      const err = r.fault || r.last_error;
      return el("tr", { "data-robot": r.id },
        el("td", {}, el("b", { text: r.id }), el("br"), el("span", { class: "muted", text: r.address })),
        el("td", {}, pill(r.state), r.sheet_used
          ? el("div", { class: "muted", text: r.sheet_job ? "sheet holds " + r.sheet_job + "'s drawing" : "sheet not confirmed since start" })
          : null, testCell(r)),
        el("td", { text: health + (r.consecutive_failures ? " (" + r.consecutive_failures + " failed checks)" : "") }),
        el("td", { text: r.driver || "—" }),
        el("td", { text: r.model || "—" }),
        el("td", { class: "path", text: calib }),
        el("td", {}, jobLink(r.current_job),
          paused.has(r.current_job) ? el("span", { class: "muted", text: " (paused, pen up)" }) : null),
        el("td", { class: err ? "err-text" : "", text: err || "—" }),
        el("td", { class: "num", text: String(byRobot[r.id] || 0) }),
        actions);
    }));
    $("fleet-empty").hidden = robots.length > 0;
  }

  function renderQueue(jobs) {
    const body = $("queue").querySelector("tbody");
    body.replaceChildren(...jobs.map((j) => {
      const path = "/v1/jobs/" + encodeURIComponent(j.id);
      const cancel = el("button", { type: "button", class: "small danger", text: "Cancel", "aria-label": "Cancel job " + j.id });
      cancel.addEventListener("click", () => act(cancel, "Cancel", () => api("POST", path + "/cancel")));
      const actions = el("td", {});
      if (j.state === "drawing") {
        // Pause answers once the arm holds with the pen up; Resume once the arm is checked
        // to be where it held and the rest of the drawing is planned.
        const hold = j.paused
          ? el("button", { type: "button", class: "small", text: "Resume", "aria-label": "Resume job " + j.id })
          : el("button", { type: "button", class: "small", text: "Pause", "aria-label": "Pause job " + j.id });
        hold.addEventListener("click", () => act(hold, j.paused ? "Resume" : "Pause",
          () => api("POST", path + (j.paused ? "/resume" : "/pause"))));
        actions.append(hold, " ");
      }
      actions.append(cancel);
      const state = j.paused ? pill("paused") : pill(j.state);
      const progress = j.state === "drawing" ? " " + j.progress.strokes_done + " / " + j.progress.strokes_total : "";
      return el("tr", { "data-job": j.id },
        el("td", { class: "num", text: j.queue_position == null ? "—" : String(j.queue_position) }),
        el("td", {}, jobLink(j.id)),
        el("td", {}, state, progress, j.paused ? el("span", { class: "muted", text: " (pen up, next stroke " + (j.paused.stroke + 1) + ")" }) : ""),
        el("td", { text: ago(j.created_at).replace(" ago", "") }),
        el("td", { text: j.robot_id || "—" }),
        el("td", { class: "num", text: String(j.attempts) }),
        actions);
    }));
    $("queue-empty").hidden = jobs.length > 0;
  }

  // Failed jobs, and drawings stopped part-way (the paper slipped, the operator canceled):
  // both can go round again or continue from a stroke. Newest first.
  function stoppedDrawings(failed, canceled) {
    const stopped = canceled.filter((j) => j.progress.strokes_done > 0 && j.links.plan_json);
    return failed.concat(stopped)
      .sort((a, b) => Date.parse(b.updated_at) - Date.parse(a.updated_at))
      .slice(0, 10);
  }

  function renderFailures(jobs) {
    const body = $("failures").querySelector("tbody");
    // Rebuilding the rows under the operator's cursor would take the focus and the number.
    const at = document.activeElement;
    if (at && at.tagName === "INPUT" && body.contains(at)) return;
    const shown = new Set(jobs.map((j) => j.id));
    for (const id of typed.keys()) if (!shown.has(id)) typed.delete(id);
    body.replaceChildren(...jobs.map((j) => {
      const retry = el("button", { type: "button", class: "small", text: "Retry", "aria-label": "Retry job " + j.id });
      retry.addEventListener("click", () => act(retry, "Retry", () => api("POST", "/v1/jobs/" + encodeURIComponent(j.id) + "/retry")));
      const actions = el("td", {}, retry);
      if (j.links.plan_json && j.progress.strokes_total > 0) {
        // Continue the same sheet on the same robot from a stroke (1-based on screen).
        const total = j.progress.strokes_total;
        const from = el("input", {
          type: "number", min: "1", max: String(total), class: "stroke-input",
          value: typed.get(j.id) || String(Math.min(j.progress.strokes_done + 1, total)),
          "aria-label": "Stroke to restart job " + j.id + " from (1 to " + total + ")",
        });
        from.addEventListener("input", () => typed.set(j.id, from.value));
        // The number says what it is on screen too, not only to a screen reader.
        const pick = el("label", { class: "stroke-pick" }, "From stroke ", from, " of " + total);
        const restart = el("button", { type: "button", class: "small", text: "Restart", "aria-label": "Restart job " + j.id + " from the stroke given" });
        restart.addEventListener("click", () => act(restart, "Restart", () => {
          const n = Number(from.value);
          if (!Number.isInteger(n) || n < 1 || n > total) {
            return Promise.reject(new Error("the stroke must be 1 to " + total));
          }
          return api("POST", "/v1/jobs/" + encodeURIComponent(j.id) + "/restart", { from_stroke: n - 1 });
        }));
        actions.append(" ", pick, " ", restart);
      }
      const reason = j.state === "canceled"
        ? "Canceled after " + j.progress.strokes_done + " of " + j.progress.strokes_total + " strokes."
        : (j.error ? j.error.code + ": " + j.error.message : "—");
      return el("tr", { "data-job": j.id },
        el("td", { text: ago(j.updated_at) }),
        el("td", {}, jobLink(j.id)),
        el("td", { class: "err-text", text: reason }),
        el("td", { text: j.robot_id || "—" }),
        actions);
    }));
    $("failures-empty").hidden = jobs.length > 0;
  }

  function renderStats(s) {
    const cards = [
      ["Portraits done", String(s.portraits_done)],
      ["Median time to portrait", duration(s.median_time_to_portrait_s)],
      ["Waiting now", String(s.waiting)],
      ["Drawing now", String(s.drawing)],
      ["Failed", String(s.failed)],
      ["Canceled", String(s.canceled)],
    ];
    $("stats").replaceChildren(...cards.map(([label, value]) =>
      el("div", { class: "stat" }, el("b", { text: value }), el("span", { class: "muted", text: label }))));
    const st = s.stage_median_ms || {};
    $("stages").querySelector("tbody").replaceChildren(el("tr", {},
      ...["face", "sketch", "strokes", "planning", "ik", "draw"].map((k) => el("td", { text: ms(st[k]) }))));
  }

  async function refresh() {
    if (busy) return;
    busy = true;
    try {
      const [robots, queue, failed, canceled, stats] = await Promise.all([
        api("GET", "/v1/robots"),
        api("GET", "/v1/queue"),
        api("GET", "/v1/jobs?state=failed&limit=10"),
        api("GET", "/v1/jobs?state=canceled&limit=10"),
        api("GET", "/v1/stats?since=" + encodeURIComponent(since())),
      ]);
      renderStats(stats);
      // The agent reports a held arm as drawing; the queue knows it is paused.
      const paused = new Set(queue.jobs.filter((j) => j.paused).map((j) => j.id));
      renderFleet(robots.robots, stats.drawings_by_robot || {}, paused);
      renderQueue(queue.jobs);
      renderFailures(stoppedDrawings(failed.jobs, canceled.jobs));
      $("updated").textContent = "Updated " + new Date().toLocaleTimeString();
      document.body.dataset.loaded = "1";
      banner("");
    } catch (e) {
      if (e.auth) { showLogin(e.message); return; }
      banner("Could not refresh: " + e.message);
    } finally {
      busy = false;
    }
  }

  function showLogin(message) {
    clearInterval(timer);
    timer = null;
    key = "";
    sessionStorage.removeItem(KEY_STORE);
    $("dash").hidden = true;
    $("login").hidden = false;
    $("login-error").textContent = message || "";
    $("login-error").hidden = !message;
    document.body.dataset.loaded = "";
    $("admin-key").focus();
  }

  function showDash() {
    $("login").hidden = true;
    $("dash").hidden = false;
    refresh();
    clearInterval(timer);
    timer = setInterval(refresh, 2000);
  }

  $("login-form").addEventListener("submit", (e) => {
    e.preventDefault();
    key = $("admin-key").value.trim();
    $("admin-key").value = "";
    sessionStorage.setItem(KEY_STORE, key);
    showDash();
  });

  $("logout").addEventListener("click", () => showLogin(""));

  $("add-form").addEventListener("submit", async (e) => {
    e.preventDefault();
    const body = { address: $("add-address").value.trim() };
    const token = $("add-token").value.trim();
    const id = $("add-id").value.trim();
    if (token) body.token = token;
    if (id) body.id = id;
    const btn = $("add-form").querySelector("button");
    btn.disabled = true;
    try {
      const r = await api("POST", "/v1/robots", body);
      $("add-result").textContent = "Added " + r.id + ".";
      $("add-result").className = "";
      $("add-form").reset();
      await refresh();
    } catch (err) {
      if (err.auth) return showLogin(err.message);
      $("add-result").textContent = "Not added: " + err.message;
      $("add-result").className = "err-text";
    } finally {
      btn.disabled = false;
    }
  });

  // Without a stored key, ask whether one is needed: a service with no admin key answers its
  // own page on this machine without one, and the key box is only shown when it is needed.
  async function start() {
    if (key) return showDash();
    try {
      const config = await api("GET", "/v1/config");
      // A key typed while this was on its way decides instead.
      if (key) return;
      if (config.admin_key_required) showLogin("");
      else showDash();
    } catch (e) {
      if (!key) showLogin("Could not reach the service: " + e.message);
    }
  }

  start();
})();
