// GeminiPainter visitor page: consent, photo (camera or file), then the job at /jobs/{id}.
// Served as a file of its own so a strict Content-Security-Policy (script-src 'self') holds.
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const FINAL = ["done", "failed", "canceled"];
  const KEY_STORE = "painter-key";

  let config = null;
  let photo = null; // Blob to send
  let photoFromCamera = false;
  let stream = null;
  let job = null;
  let pollTimer = null;
  let pollGen = 0; // bumps whenever the followed job changes, so stale polls stop
  let uploadAbort = null;
  let waitTimer = null;
  let countdownTimer = null;
  let urls = {}; // object URLs we made, revoked on reset
  let shown = {}; // artifacts already on screen for the current job
  let planLines = null;
  let planSvgText = null;
  let retryChecked = -1;
  let retryWhy = "";

  // ---------------------------------------------------------------- helpers
  const keyInput = $("key");
  keyInput.value = localStorage.getItem(KEY_STORE) || "";
  keyInput.addEventListener("change", () => localStorage.setItem(KEY_STORE, keyInput.value.trim()));

  function headers(extra) {
    const h = Object.assign({}, extra || {});
    const k = keyInput.value.trim();
    if (k) h.Authorization = "Bearer " + k;
    return h;
  }

  async function errorOf(resp) {
    try {
      const j = await resp.json();
      if (j && j.error) return j.error;
    } catch (_) { /* not JSON */ }
    return { code: "http_" + resp.status, message: "The service answered " + resp.status + "." };
  }

  function duration(s) {
    s = Math.max(0, Math.round(s));
    if (s < 60) return s + " s";
    if (s < 3600) {
      const m = Math.floor(s / 60), r = s % 60;
      return m + " min" + (r ? " " + r + " s" : "");
    }
    const plural = (n, unit) => n + " " + unit + (n === 1 ? "" : "s");
    if (s < 2 * 86400) return plural(Math.round(s / 3600), "hour");
    return plural(Math.round(s / 86400), "day");
  }

  function setStatus(kind, text, detail) {
    const el = $("status");
    el.className = "status" + (kind ? " " + kind : "");
    el.textContent = text;
    if (detail) {
      const d = document.createElement("span");
      d.className = "detail";
      d.textContent = detail;
      el.appendChild(d);
    }
  }

  function setNote(text) {
    $("note").textContent = text || "";
    $("note").hidden = !text;
  }

  function markState(s) {
    $("job").dataset.state = s;
  }

  function objectUrl(slot, blob) {
    if (urls[slot]) URL.revokeObjectURL(urls[slot]);
    urls[slot] = URL.createObjectURL(blob);
    return urls[slot];
  }

  function jobIdFromLocation() {
    const m = location.pathname.match(/^\/jobs\/([A-Za-z0-9-]{1,64})\/?$/);
    if (m) return m[1];
    const h = location.hash.match(/^#(?:job=)?([A-Za-z0-9-]{8,64})$/);
    return h ? h[1] : null;
  }

  function sleep(ms) {
    return new Promise((resolve) => { waitTimer = setTimeout(resolve, ms); });
  }

  // ---------------------------------------------------------------- consent
  async function loadConfig() {
    try {
      const resp = await fetch("/v1/config");
      if (resp.ok) config = await resp.json();
    } catch (_) { /* offline: generic wording below */ }
    const items = [];
    const gemini = config && config.sketch_backend === "gemini";
    items.push(gemini
      ? "We find your face in the photo and send only the face (cropped, in grey) to Google's Gemini service, which turns it into a line sketch."
      : "We find your face in the photo and turn it into a line sketch on this computer; nothing is sent to anyone else.");
    items.push("A robot arm then draws the sketch on paper with a pen.");
    if (config) {
      items.push(config.photo_retention_s === 0
        ? "Your photo is deleted as soon as the sketch exists."
        : "Your photo is kept for " + duration(config.photo_retention_s) + " after the sketch exists, then deleted.");
      items.push(config.artifact_retention_s == null
        ? "The sketch, the pen strokes and the drawing stay on this service until the organisers clear it. Anyone with the link to your portrait can see them."
        : "The sketch, the pen strokes and the drawing are kept for " + duration(config.artifact_retention_s) + ", then deleted. Anyone with the link to your portrait can see them.");
    } else {
      items.push("We could not read how long things are kept; ask the organisers before you agree.");
    }
    items.push("You can cancel at any moment.");
    const ul = $("consent-text");
    ul.replaceChildren(...items.map((t) => {
      const li = document.createElement("li");
      li.textContent = t;
      return li;
    }));
  }

  $("agree").addEventListener("change", () => {
    $("capture").hidden = !$("agree").checked;
    if (!$("agree").checked) closeCamera();
  });

  // ---------------------------------------------------------------- photo
  const coarse = window.matchMedia && window.matchMedia("(pointer: coarse)").matches;
  const canStream = !!(navigator.mediaDevices && navigator.mediaDevices.getUserMedia && window.isSecureContext);
  if (coarse) {
    // Phones: the system camera app is the best camera there is.
    $("photo").setAttribute("capture", "user");
    $("pick-text").textContent = "Take or choose a photo";
    $("pick-label").classList.add("primary");
  }
  if (canStream && !coarse) $("camera-btn").hidden = false;
  if (canStream && coarse) {
    $("camera-btn").hidden = false;
    $("camera-btn").classList.remove("primary");
  }

  $("photo").addEventListener("change", (e) => {
    const f = e.target.files && e.target.files[0];
    if (!f) return;
    photoFromCamera = false;
    review(f);
    e.target.value = "";
  });

  function review(blob) {
    photo = blob;
    $("upload-error").hidden = true;
    $("send").hidden = false;
    $("send").querySelector("span").textContent = "Send";
    $("retake").classList.remove("primary");
    $("retake").querySelector("span").textContent = photoFromCamera ? "Retake" : "Another photo";
    $("preview").src = objectUrl("preview", blob);
    $("review").hidden = false;
    $("pickers").hidden = true;
    $("camera").hidden = true;
    $("send").focus();
  }

  async function openCamera() {
    setNote("");
    try {
      stream = await navigator.mediaDevices.getUserMedia({
        video: { facingMode: "user", width: { ideal: 1280 }, height: { ideal: 960 } },
        audio: false,
      });
    } catch (e) {
      stream = null;
      showCaptureProblem("The camera could not be opened (" + (e && e.name ? e.name : "no camera") + "). Choose a photo instead.");
      return;
    }
    const v = $("video");
    v.srcObject = stream;
    try { await v.play(); } catch (_) { /* autoplay of a muted stream is allowed */ }
    $("camera").hidden = false;
    $("pickers").hidden = true;
    $("review").hidden = true;
    $("shoot").disabled = false;
    $("shoot").focus();
  }

  function closeCamera() {
    clearInterval(countdownTimer);
    $("countdown").hidden = true;
    if (stream) stream.getTracks().forEach((t) => t.stop());
    stream = null;
    $("video").srcObject = null;
    $("camera").hidden = true;
    if ($("review").hidden) $("pickers").hidden = false;
  }

  function showCaptureProblem(text) {
    const p = $("capture").querySelector(".hint");
    p.textContent = text;
    p.classList.add("err-text");
    $("pickers").hidden = false;
  }

  $("camera-btn").addEventListener("click", openCamera);
  $("camera-close").addEventListener("click", closeCamera);
  $("shoot").addEventListener("click", () => {
    $("shoot").disabled = true;
    let n = 3;
    const cd = $("countdown");
    cd.textContent = String(n);
    cd.hidden = false;
    clearInterval(countdownTimer);
    countdownTimer = setInterval(() => {
      n -= 1;
      if (n > 0) { cd.textContent = String(n); return; }
      clearInterval(countdownTimer);
      cd.hidden = true;
      grabFrame();
    }, 1000);
  });

  function grabFrame() {
    const v = $("video");
    const w = v.videoWidth, h = v.videoHeight;
    if (!w || !h) {
      closeCamera();
      showCaptureProblem("The camera sent no picture. Choose a photo instead.");
      return;
    }
    const c = document.createElement("canvas");
    c.width = w;
    c.height = h;
    c.getContext("2d").drawImage(v, 0, 0, w, h);
    c.toBlob((blob) => {
      closeCamera();
      if (!blob) { showCaptureProblem("The picture could not be taken. Choose a photo instead."); return; }
      photoFromCamera = true;
      review(blob);
    }, "image/jpeg", 0.92);
  }

  $("retake").addEventListener("click", retake);
  function retake() {
    $("review").hidden = true;
    photo = null;
    if (photoFromCamera && canStream) openCamera();
    else { $("pickers").hidden = false; $("photo").click(); }
  }

  // ---------------------------------------------------------------- upload
  $("send").addEventListener("click", send);

  async function send() {
    if (!photo) return;
    resetJob();
    $("job").hidden = false;
    $("capture").hidden = true;
    $("consent").hidden = true;
    $("cancel").hidden = false;
    markState("sending");
    // One key per photo: a retry after a dropped connection finds the same job.
    const idem = crypto.randomUUID ? crypto.randomUUID() : String(Date.now()) + "-" + Math.random();
    const form = new FormData();
    form.append("image", photo, photoFromCamera ? "camera.jpg" : (photo.name || "photo"));
    let netFailures = 0;
    for (;;) {
      uploadAbort = new AbortController();
      setStatus("", netFailures ? "Connection trouble, sending again…" : "Sending your photo…");
      let resp;
      try {
        resp = await fetch("/v1/jobs", {
          method: "POST", body: form, signal: uploadAbort.signal,
          headers: headers({ "Idempotency-Key": idem }),
        });
      } catch (e) {
        if (uploadAbort.signal.aborted) return;
        netFailures += 1;
        if (netFailures >= 4) {
          uploadFailed("network", "We could not reach the service.", "Check the Wi-Fi and try again.", true);
          return;
        }
        await sleep(1500 * netFailures);
        if (uploadAbort.signal.aborted) return;
        continue;
      }
      uploadAbort = null;
      if (resp.status === 202 || resp.status === 200) {
        const j = await resp.json();
        follow(j.id, true);
        render(j);
        return;
      }
      const err = await errorOf(resp);
      if (resp.status === 429) {
        const wait = Math.max(1, Number(resp.headers.get("Retry-After")) || 5);
        markState("rate_limited");
        if (!(await countdown(wait, "Lots of photos from here right now.", (s) => "We will send yours again in " + s + "."))) return;
        continue;
      }
      // A short wait means the service is busy this moment (photos arriving together), not
      // that the queue is full: it is worth sending again by itself.
      const busyFor = Number(resp.headers.get("Retry-After"));
      if (resp.status === 503 && err.code === "no_capacity" && busyFor > 0 && busyFor <= 10) {
        markState("busy");
        if (!(await countdown(busyFor, "Many photos are arriving at once.", (s) => "We will send yours again in " + s + "."))) return;
        continue;
      }
      const [title, detail, resend] = uploadWords(resp.status, err);
      uploadFailed(err.code, title, detail, resend);
      return;
    }
  }

  // Waits `seconds`, showing the time left; false when the visitor canceled meanwhile.
  async function countdown(seconds, text, detail) {
    const token = uploadAbort = new AbortController();
    for (let s = seconds; s > 0; s--) {
      setStatus("warn", text, detail(duration(s)));
      await sleep(1000);
      if (token.signal.aborted) return false;
    }
    return !token.signal.aborted;
  }

  // [title, detail, whether sending the same photo again can work]
  function uploadWords(status, err) {
    switch (err.code) {
      case "no_face":
        return ["No face found.", err.message, false];
      case "face_too_small":
        return ["Move a little closer.", err.message, false];
      case "no_capacity":
        return ["The queue is full right now.", "Lots of portraits are waiting. Please try again in a few minutes.", true];
      case "shutting_down":
        return ["The service is restarting.", "Please try again in a moment.", true];
      case "unauthorized":
        document.querySelector("footer details").open = true;
        if (keyInput.value.trim()) {
          return ["This API key is not accepted.", "Check it with the organisers and correct it under Settings below.", true];
        }
        return ["This service needs an API key.", "Ask the organisers for one and enter it under Settings below.", true];
      case "image_too_large":
      case "image_too_small":
      case "not_an_image":
      case "unsupported_image":
      case "corrupt_image":
        return ["We cannot use this file.", err.message, false];
      default:
        return [status >= 500 ? "Something went wrong on our side." : "The photo was not accepted.", err.message, status >= 500];
    }
  }

  // The refusal is shown on the photo it is about, with the way forward as the main button.
  function uploadFailed(code, text, detail, resend) {
    markState("error:" + code);
    $("job").hidden = true;
    $("consent").hidden = true;
    $("capture").hidden = false;
    $("review").hidden = false;
    $("pickers").hidden = true;
    const box = $("upload-error");
    box.replaceChildren(document.createTextNode(text));
    if (detail) {
      const d = document.createElement("span");
      d.className = "detail";
      d.textContent = detail;
      box.appendChild(d);
    }
    box.className = "status " + (resend ? "warn" : "error");
    box.hidden = false;
    $("send").hidden = !resend;
    $("send").querySelector("span").textContent = "Send again";
    $("retake").classList.toggle("primary", !resend);
    $("retake").querySelector("span").textContent = photoFromCamera ? "Retake" : "Another photo";
    box.scrollIntoView({ block: "nearest" });
    (resend ? $("send") : $("retake")).focus();
  }

  // ---------------------------------------------------------------- the job
  function follow(id, push) {
    pollGen += 1;
    job = { id };
    const path = "/jobs/" + encodeURIComponent(id);
    if (push && location.pathname !== path) history.pushState({ job: id }, "", path);
    $("job-link").href = path;
    $("job-link").textContent = location.origin + path;
    $("link-row").hidden = false;
    poll(pollGen, 0);
  }

  async function poll(gen, delay) {
    clearTimeout(pollTimer);
    pollTimer = setTimeout(async () => {
      if (gen !== pollGen) return;
      let next = 1000;
      try {
        const resp = await fetch("/v1/jobs/" + encodeURIComponent(job.id), { headers: headers() });
        if (gen !== pollGen) return;
        if (resp.ok) {
          render(await resp.json());
          setNote("");
        } else if (resp.status === 404) {
          markState("error:not_found");
          setStatus("error", "There is no portrait at this link.", "It may have been cleared by the organisers.");
          $("cancel").hidden = true;
          $("again").hidden = false;
          return;
        } else if (resp.status === 429) {
          next = 1000 * Math.max(1, Number(resp.headers.get("Retry-After")) || 2);
        } else {
          const err = await errorOf(resp);
          if (resp.status === 401) {
            document.querySelector("footer details").open = true;
            // Nothing of the job can be shown without the key; say so instead of "looking up".
            if (!job.state) {
              markState("error:unauthorized");
              setStatus("error", keyInput.value.trim() ? "This API key is not accepted." : "This portrait needs the organisers' API key.",
                "Enter it under Settings below; the page looks again by itself.");
            }
          }
          setNote(err.message);
          next = 3000;
        }
      } catch (_) {
        setNote("Connection trouble, still trying…");
        next = 3000;
      }
      // A failed or canceled drawing can still go round again (the operator's Retry, or
      // Restart from a stroke), so the page keeps looking, slowly; only done is the end.
      if (gen === pollGen && job.state !== "done") poll(gen, FINAL.includes(job.state) ? Math.max(next, 5000) : next);
    }, delay);
  }

  // What went wrong at a robot, in a visitor's words; the job's own message is for operators.
  const ROBOT_WORDS = {
    robot_lost: "We lost contact with the robot.",
    robot_stalled: "The robot stopped answering.",
    robot_auth: "The robot refused our connection.",
    drawing_aborted: "The drawing was stopped at the robot.",
    robot_failed: "The robot reported a problem.",
    plan_out_of_reach: "The drawing did not fit that robot's paper.",
    robot_busy: "The robot was busy.",
    robot_removed: "The robot was taken out of service.",
    interrupted: "The drawing was interrupted.",
  };

  const WORDS = {
    queued: "Waiting for the artist…",
    sketching: "Drawing a sketch of you…",
    planning: "Planning the pen strokes…",
    ready: "Waiting for a free robot…",
    drawing: "The robot is drawing!",
    done: "Done! Come and pick up your portrait.",
    canceled: "Canceled. Nothing more will be drawn.",
    failed: "Sorry, this portrait could not be finished.",
  };

  function render(j) {
    job = j;
    markState(j.state);
    $("job").dataset.paused = j.paused ? "1" : "";
    const p = j.progress || { strokes_done: 0, strokes_total: 0 };
    let kind = "", detail = "";
    if (["queued", "sketching", "planning", "ready"].includes(j.state) && j.queue_position) {
      detail = j.queue_position === 1 ? "You are next." : "You are number " + j.queue_position + " in line.";
    }
    if (j.state === "ready" && j.first_stroke > 0 && !j.attempts) {
      detail = (detail ? detail + " " : "") + "The robot will carry on from stroke " + (j.first_stroke + 1) +
        " of " + p.strokes_total + " on the same sheet.";
    }
    let title = WORDS[j.state] || j.state;
    if (j.state === "drawing" && j.paused) {
      // The operator stopped the arm (the pen ran dry, the paper slipped): it goes on from
      // the stroke it was drawing.
      kind = "warn";
      title = "Paused by the operator";
      detail = "The robot lifted its pen after " + p.strokes_done + " of " + p.strokes_total +
        " strokes and waits; it carries on from there in a moment.";
    } else if (j.state === "drawing") {
      detail = p.strokes_done + " of " + p.strokes_total + " strokes";
      if (j.robot_id) detail += " on " + j.robot_id;
      if (j.eta_s != null) detail += ", about " + duration(Math.ceil(j.eta_s)) + " left";
      detail += ".";
    }
    if (j.state === "done") kind = "ok";
    if (j.state === "failed") {
      kind = "error";
      const why = j.error && ROBOT_WORDS[j.error.code];
      detail = why ? why + " Please ask the organisers to draw it again." : (j.error && j.error.message) || "Something went wrong.";
    }
    if (j.state === "canceled") kind = "warn";
    setStatus(kind, title, detail);

    const bar = $("bar");
    bar.hidden = !(j.state === "drawing" || (j.state === "done" && p.strokes_total > 0));
    bar.max = Math.max(1, p.strokes_total);
    bar.value = j.state === "done" ? bar.max : p.strokes_done;

    $("cancel").hidden = FINAL.includes(j.state);
    $("again").hidden = !FINAL.includes(j.state);

    if (j.state === "ready" && j.attempts > 0) checkRetry(j);
    if (j.sketch_backend === "local" && j.fallback_reason) {
      $("sketch-cap").textContent = "The sketch. The online artist (Gemini) was not available, so the built-in one drew it.";
    }

    const links = j.links || {};
    if (links.sketch) showImage("sketch", links.sketch);
    if (links.plan && !FINAL.includes(j.state)) showPlan(links.plan);
    if (planLines) paintProgress(j.state === "done" ? planLines.length : p.strokes_done, j.state === "drawing");
    // The plan shows what is still to come; after a stop it shows how far the pen got.
    const stopped = (j.state === "failed" || j.state === "canceled") && p.strokes_done > 0;
    $("live").hidden = !planLines || !(j.state === "ready" || j.state === "drawing" || stopped);
    if (links.drawing && j.state === "done") showImage("drawing", links.drawing);
    if (j.state === "done") offerDownloads(j);
    if (j.artifacts_expired_at) {
      setStatus(kind, title, "The sketch and the drawing of this portrait were deleted on " +
        new Date(j.artifacts_expired_at).toLocaleDateString() + ", as this service keeps them only for a while.");
    }
  }

  // A job back in `ready` after a drawing started lost its robot: say why from its events.
  async function checkRetry(j) {
    const max = (config && config.max_draw_attempts) || null;
    const attemptText = "It will start again on a fresh sheet" + (max ? " (attempt " + (j.attempts + 1) + " of " + max + ")." : ".");
    markState("ready:retrying");
    if (retryChecked === j.attempts) {
      setStatus("warn", retryWhy || "The robot stopped before finishing.", attemptText);
      return;
    }
    retryChecked = j.attempts;
    retryWhy = "";
    setStatus("warn", "The robot stopped before finishing.", attemptText);
    try {
      const resp = await fetch("/v1/jobs/" + encodeURIComponent(j.id) + "/events", { headers: headers() });
      if (!resp.ok) return;
      const ev = (await resp.json()).events || [];
      const last = ev.filter((e) => e.kind === "requeued").pop();
      if (!last || !last.detail) return;
      const code = last.detail.split(":")[0];
      retryWhy = ROBOT_WORDS[code] || "The robot stopped before finishing.";
      if (job.state === "ready") setStatus("warn", retryWhy, attemptText);
    } catch (_) { /* the generic words stay */ }
  }

  async function fetchBlob(url) {
    const resp = await fetch(url, { headers: headers() });
    if (!resp.ok) throw new Error(String(resp.status));
    return resp.blob();
  }

  async function showImage(slot, url) {
    if (shown[slot]) return;
    shown[slot] = true;
    try {
      const blob = await fetchBlob(url);
      $(slot).src = objectUrl(slot, blob);
      $(slot + "-fig").hidden = false;
      if (slot === "drawing") {
        const a = $("dl-png");
        a.href = urls[slot];
        a.download = "portrait-" + job.id.slice(-8) + ".png";
      }
    } catch (_) { shown[slot] = false; }
  }

  async function showPlan(url) {
    if (shown.plan) return;
    shown.plan = true;
    try {
      const blob = await fetchBlob(url);
      planSvgText = await blob.text();
      const doc = new DOMParser().parseFromString(planSvgText, "image/svg+xml");
      const svg = doc.documentElement;
      if (svg.nodeName !== "svg") throw new Error("not svg");
      svg.removeAttribute("width");
      svg.removeAttribute("height");
      svg.setAttribute("aria-hidden", "true");
      const node = document.importNode(svg, true);
      $("live-svg").replaceChildren(node);
      planLines = Array.from(node.querySelectorAll("#strokes polyline"));
      render(job);
    } catch (_) { shown.plan = false; }
  }

  function paintProgress(done, drawing) {
    planLines.forEach((l, i) => {
      l.classList.toggle("done", i < done);
      l.classList.toggle("now", drawing && i === done);
    });
  }

  async function offerDownloads(j) {
    if (shown.downloads) return;
    shown.downloads = true;
    const links = j.links || {};
    try {
      if (links.plan) {
        const text = planSvgText || (await (await fetchBlob(links.plan)).text());
        const a = $("dl-svg");
        a.href = objectUrl("svg", new Blob([text], { type: "image/svg+xml" }));
        a.download = "portrait-" + j.id.slice(-8) + ".svg";
        a.hidden = false;
      } else {
        $("dl-svg").hidden = true;
      }
      $("dl-png").hidden = !links.drawing;
      $("downloads").hidden = false;
    } catch (_) { shown.downloads = false; }
  }

  $("cancel").addEventListener("click", async () => {
    if (uploadAbort) {
      uploadAbort.abort();
      uploadAbort = null;
      clearTimeout(waitTimer);
      markState("canceled");
      setStatus("warn", "Canceled. Your photo was not sent.");
      $("cancel").hidden = true;
      $("again").hidden = false;
    }
    if (!job || !job.id) return;
    $("cancel").disabled = true;
    try {
      const resp = await fetch("/v1/jobs/" + encodeURIComponent(job.id) + "/cancel", { method: "POST", headers: headers() });
      if (resp.ok) render(await resp.json());
      else if (resp.status === 409) poll(pollGen, 0); // already final: show how it ended
      else setNote((await errorOf(resp)).message);
    } catch (_) {
      setNote("Could not reach the service to cancel; try again.");
    } finally {
      $("cancel").disabled = false;
    }
  });

  $("again").addEventListener("click", () => {
    history.pushState({}, "", "/");
    start();
  });

  function resetJob() {
    pollGen += 1;
    clearTimeout(pollTimer);
    job = null;
    shown = {};
    planLines = null;
    planSvgText = null;
    retryChecked = -1;
    retryWhy = "";
    for (const k of Object.keys(urls)) if (k !== "preview") { URL.revokeObjectURL(urls[k]); delete urls[k]; }
    ["sketch-fig", "drawing-fig", "downloads", "live", "bar", "note", "again", "link-row"].forEach((id) => { $(id).hidden = true; });
    $("live-svg").replaceChildren();
    $("sketch-cap").textContent = "The sketch";
  }

  // ---------------------------------------------------------------- routing
  function start() {
    resetJob();
    closeCamera();
    if (uploadAbort) { uploadAbort.abort(); uploadAbort = null; }
    clearTimeout(waitTimer);
    const id = jobIdFromLocation();
    if (id) {
      $("consent").hidden = true;
      $("capture").hidden = true;
      $("job").hidden = false;
      markState("loading");
      setStatus("", "Looking up your portrait…");
      follow(id, false);
      return;
    }
    photo = null;
    $("job").hidden = true;
    $("consent").hidden = false;
    $("agree").checked = false;
    $("capture").hidden = true;
    $("review").hidden = true;
    $("pickers").hidden = false;
    $("send").querySelector("span").textContent = "Send";
    $("retake").querySelector("span").textContent = "Retake";
    const hint = $("capture").querySelector(".hint");
    hint.textContent = "Face the camera in good light, with your whole face in the picture.";
    hint.classList.remove("err-text");
  }

  window.addEventListener("popstate", start);
  loadConfig();
  start();
})();
