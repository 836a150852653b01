// The live view of a rackfocus farm: jobs and workers from /api/events (server-sent
// events, read with fetch so the token can travel in a header), and the shown job's
// current frame as it fills in, tiles outlined in the colour of the worker that traced them.
"use strict";

const state = {
  token: sessionStorage.getItem("rackfocus-token") || "",
  shown: null, // the job the user picked (null: the first running one, else the newest)
  farm: null,
  seen: new Map(), // worker id -> [samples, time] at the previous update, for samples/s
  rates: new Map(),
  picture: { busy: false, version: null, at: 0 },
  pictures: 0, // pictures drawn, for tests and the curious
};
window.rackfocusView = state;

const $ = (id) => document.getElementById(id);

function headers() {
  return state.token ? { Authorization: "Bearer " + state.token } : {};
}

function colour(id) {
  return `hsl(${(id * 137.508) % 360}, 80%, 60%)`;
}

function seconds(s) {
  if (!(s > 0)) return "–";
  if (s < 90) return `${s.toFixed(0)} s`;
  if (s < 5400) return `${(s / 60).toFixed(1)} min`;
  return `${(s / 3600).toFixed(1)} h`;
}

function rate(r) {
  if (!(r > 0)) return "–";
  if (r >= 1e6) return `${(r / 1e6).toFixed(2)} M`;
  if (r >= 1e3) return `${(r / 1e3).toFixed(1)} k`;
  return r.toFixed(0);
}

function shownJob(farm) {
  const jobs = farm.jobs;
  return (
    jobs.find((j) => j.id === state.shown) ||
    jobs.find((j) => j.state === "running") ||
    jobs[0] ||
    null
  );
}

function cell(tr, text) {
  const td = document.createElement("td");
  td.textContent = text;
  tr.appendChild(td);
  return td;
}

function drawJobs(farm, shown) {
  const body = $("jobs");
  body.replaceChildren();
  for (const j of farm.jobs) {
    const tr = document.createElement("tr");
    tr.className = "job" + (shown && j.id === shown.id ? " shown" : "");
    tr.dataset.job = j.id;
    tr.onclick = () => {
      state.shown = j.id;
      state.picture.version = null;
      update(state.farm);
    };
    cell(tr, `${j.id} ${j.scene.split("/").pop()}`);
    cell(tr, j.state);
    const pct = j.units_total ? (100 * j.units_done) / j.units_total : 0;
    cell(tr, `${pct.toFixed(0)}%`);
    cell(tr, j.state === "running" ? rate(j.samples_per_second) : "–");
    cell(tr, j.state === "running" ? seconds(j.eta_seconds) : "–");
    body.appendChild(tr);
  }
}

function drawWorkers(farm) {
  const now = performance.now();
  const body = $("workers");
  body.replaceChildren();
  for (const w of farm.workers) {
    const before = state.seen.get(w.id);
    if (before && now > before[1] && w.samples >= before[0]) {
      const r = ((w.samples - before[0]) * 1000) / (now - before[1]);
      // Heartbeats carry the counts about once a second: smooth over them.
      state.rates.set(w.id, 0.7 * (state.rates.get(w.id) || r) + 0.3 * r);
    }
    state.seen.set(w.id, [w.samples, now]);
    const tr = document.createElement("tr");
    tr.dataset.worker = w.id;
    const td = cell(tr, "");
    const sw = document.createElement("span");
    sw.className = "swatch";
    sw.style.background = colour(w.id);
    td.append(sw, `${w.name}${w.quarantined ? " (quarantined)" : ""}`);
    cell(tr, String(w.threads));
    cell(tr, String(w.units_in_flight));
    cell(tr, w.live ? rate(state.rates.get(w.id)) : "–");
    body.appendChild(tr);
  }
}

async function drawPicture(job) {
  const p = state.picture;
  const version = `${job.id}/${job.frame}/${job.units_done}/${job.state}`;
  if (p.busy || p.version === version || performance.now() - p.at < 200) return;
  p.busy = true;
  p.at = performance.now();
  try {
    const base = `/api/jobs/${job.id}/frames/${job.frame}`;
    const [img, tiles] = await Promise.all([
      fetch(`${base}/preview`, { headers: headers() }),
      fetch(`${base}/tiles`, { headers: headers() }),
    ]);
    if (!img.ok) return;
    const bitmap = await createImageBitmap(await img.blob());
    const pic = $("picture");
    const over = $("overlay");
    for (const c of [pic, over]) {
      c.width = bitmap.width;
      c.height = bitmap.height;
    }
    pic.getContext("2d").drawImage(bitmap, 0, 0);
    const ctx = over.getContext("2d");
    ctx.clearRect(0, 0, over.width, over.height);
    if (tiles.ok) {
      const t = await tiles.json();
      ctx.lineWidth = Math.max(1, Math.round(t.tile / 24));
      t.painters.forEach((worker, i) => {
        if (!worker) return;
        const x = (i % t.tiles_x) * t.tile;
        const y = Math.floor(i / t.tiles_x) * t.tile;
        const w = Math.min(t.tile, t.rect[2] - x);
        const h = Math.min(t.tile, t.rect[3] - y);
        ctx.strokeStyle = colour(worker);
        ctx.strokeRect(x + ctx.lineWidth / 2, y + ctx.lineWidth / 2, w - ctx.lineWidth, h - ctx.lineWidth);
      });
    }
    p.version = version;
    state.pictures += 1;
    document.body.dataset.pictures = String(state.pictures);
  } finally {
    p.busy = false;
  }
}

function update(farm) {
  state.farm = farm;
  const shown = shownJob(farm);
  const running = farm.jobs.filter((j) => j.state === "running").length;
  $("summary").textContent =
    `${farm.workers.filter((w) => w.live).length} workers · ${running} running · ` +
    `${farm.units_in_flight} units in flight · ${farm.units_merged} merged` +
    (farm.determinism_violations ? ` · ${farm.determinism_violations} VIOLATIONS` : "");
  drawJobs(farm, shown);
  drawWorkers(farm);
  if (!shown) {
    $("frame-title").textContent = "No job yet";
    return;
  }
  const pct = shown.units_total ? (100 * shown.units_done) / shown.units_total : 0;
  $("frame-title").textContent = `Job ${shown.id}: ${shown.scene.split("/").pop()}`;
  $("caption").textContent =
    `frame ${shown.frame ?? "–"} · ${shown.state} · ${pct.toFixed(1)}% of units · ` +
    `${rate(shown.samples_per_second)} samples/s · ETA ${seconds(shown.eta_seconds)}` +
    (shown.error ? ` · ${shown.error}` : "");
  document.body.dataset.job = String(shown.id);
  document.body.dataset.state = shown.state;
  if (shown.frame != null) drawPicture(shown);
}

function needToken(message) {
  $("view").style.display = "none";
  $("login").style.display = "block";
  $("login-error").textContent = message || "";
}

$("login-form").onsubmit = (e) => {
  e.preventDefault();
  state.token = $("token").value.trim();
  sessionStorage.setItem("rackfocus-token", state.token);
  $("login").style.display = "none";
  $("view").style.display = "";
  listen();
};

async function listen() {
  let wait = 500;
  for (;;) {
    try {
      const r = await fetch("/api/events", { headers: headers() });
      if (r.status === 401) {
        needToken(state.token ? "That token is not one of this farm's client tokens." : "");
        return;
      }
      if (!r.ok) throw new Error(`HTTP ${r.status}`);
      wait = 500;
      const reader = r.body.getReader();
      const dec = new TextDecoder();
      let buf = "";
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buf += dec.decode(value, { stream: true });
        let end;
        while ((end = buf.indexOf("\n\n")) >= 0) {
          const event = buf.slice(0, end);
          buf = buf.slice(end + 2);
          const data = event.split("\n").filter((l) => l.startsWith("data: ")).map((l) => l.slice(6)).join("\n");
          if (data) update(JSON.parse(data));
        }
      }
    } catch (e) {
      $("summary").textContent = `reconnecting (${e.message || e})`;
    }
    await new Promise((res) => setTimeout(res, wait));
    wait = Math.min(wait * 2, 5000);
  }
}

listen();
