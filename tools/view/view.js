// lawn-hil operator view (docs/view.md): one page for a live run (Server-Sent Events) and for playback.
// Plain SVG, no library. Scene coordinates are the scenario's ENU metres; SVG y = -north.
"use strict";
(function () {
  const NS = "http://www.w3.org/2000/svg";
  const $ = (id) => document.getElementById(id);
  // Bounded memory through a whole run: the track is capped (older half thinned), the timeline keeps EVENTS_MAX
  // entries and LIST_MAX list items, the latency figures LAT_MAX samples.
  const TRACK_MAX = 4000, EVENTS_MAX = 2000, LIST_MAX = 300, LAT_MAX = 5000, GAMMA_RANGE_DB = 30;
  const stats = { latencies: [], server: [], transit: [], updates: 0, frames: 0, lastSeq: -1 };
  window.viewStats = stats;
  let scene = null, unit = 1, mode = "live", rec = null;
  let track = [], events = [];
  const drawn = { track: null, ues: null, gamma: null, tlT: null };
  let lastUes = [], lastTruth = [];

  function el(tag, attrs, parent) {
    const e = document.createElementNS(NS, tag);
    for (const k in attrs) e.setAttribute(k, attrs[k]);
    if (parent) parent.appendChild(e);
    return e;
  }
  const pts = (ring) => ring.map((p) => `${p[0].toFixed(2)},${(-p[1]).toFixed(2)}`).join(" ");
  const fmt = (x, d = 1, u = "") => (x === null || x === undefined || Number.isNaN(x)) ? "-" : `${Number(x).toFixed(d)}${u}`;
  const fmtT = (t) => (t === null || t === undefined) ? "-" : `${Number(t).toFixed(1)} s`;

  // ---------------------------------------------------------------------------------------------------- scene
  function drawScene(s) {
    scene = s;
    $("title").textContent = `lawn-hil · ${s.name} (seed ${s.seed})`;
    const xs = [], ys = [];
    const add = (p) => { xs.push(p[0]); ys.push(p[1]); };
    (s.area || []).forEach(add);
    (s.obstacles || []).forEach((o) => o.polygon.forEach(add));
    add(s.home); (s.ues || []).forEach((u) => add(u.position)); (s.planned || []).forEach(add);
    let x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...ys), y1 = Math.max(...ys);
    const span = Math.max(x1 - x0, y1 - y0, 20), m = 0.12 * span;
    x0 -= m; x1 += m; y0 -= m; y1 += m;
    unit = span / 60;
    const svg = $("map");
    svg.setAttribute("viewBox", `${x0} ${-y1} ${x1 - x0} ${y1 - y0}`);
    svg.style.fontSize = `${(1.7 * unit).toFixed(3)}px`;
    for (const t of (s.basemap && s.basemap.tiles) || []) {  // the site under everything (--basemap)
      el("image", { href: t.href, x: t.x, y: t.y, width: t.w, height: t.h, preserveAspectRatio: "none",
        class: "tile", "data-z": t.z }, $("l-basemap"));
    }
    if (!(s.basemap && s.basemap.tiles && s.basemap.tiles.length)) $("layer-basemap-row").style.display = "none";
    if (s.field) $("layer-truth-row").style.display = "none";  // a field log: no truth
    if (s.area && s.area.length) el("polygon", { points: pts(s.area), class: "area" }, $("l-area"));
    for (const o of s.obstacles || []) {
      const p = el("polygon", { points: pts(o.polygon), class: "obstacle" }, $("l-obstacles"));
      el("title", {}, p).textContent = `${o.name} ${o.height_m} m`;
    }
    if (s.fence && s.fence.enabled) {
      el("circle", { cx: s.home[0], cy: -s.home[1], r: s.fence.radius_m, class: "fence" }, $("l-fence"));
    }
    el("polyline", { points: pts(s.planned || []), class: "planned", id: "planned" }, $("l-planned"));
    el("polyline", { points: "", class: "track", id: "track" }, $("l-track"));
    const h = el("g", { id: "home" }, $("l-home"));
    el("circle", { cx: s.home[0], cy: -s.home[1], r: 1.6 * unit, class: "home" }, h);
    el("text", { x: s.home[0] + 2 * unit, y: -s.home[1] + 1 * unit }, h).textContent = "H";
    // gNB: its bearing from the mission origin as a ray to the map's edge, labelled with bearing and distance
    const g = s.gnb || { position: s.mission_origin, bearing_deg: 0 }, o = s.mission_origin, gg = $("l-gnb");
    const dx = g.position[0] - o[0], dy = g.position[1] - o[1], d = Math.hypot(dx, dy);
    const inside = g.position[0] > x0 && g.position[0] < x1 && g.position[1] > y0 && g.position[1] < y1;
    const reach = inside ? d : 0.95 * Math.min(Math.abs((dx > 0 ? x1 - o[0] : o[0] - x0) / (dx / d || 1e-9)),
      Math.abs((dy > 0 ? y1 - o[1] : o[1] - y0) / (dy / d || 1e-9)));
    const ex = o[0] + dx / d * reach, ey = o[1] + dy / d * reach;
    if (s.gnb && d > 0) {  // a field log knows no gNB
      el("line", { x1: o[0], y1: -o[1], x2: ex, y2: -ey, class: "gnb-ray" }, gg);
      el("circle", { cx: ex, cy: -ey, r: 1.2 * unit, class: "gnb" }, gg);
      el("text", { x: ex + 1.5 * unit, y: -ey, id: "gnb-label" }, gg).textContent =
        `gNB ${g.bearing_deg.toFixed(0)}° ${d.toFixed(0)} m`;
    }
    $("uav").firstElementChild.setAttribute("transform", `scale(${(0.7 * unit).toFixed(3)})`);
    // scale bar: a round length near a fifth of the view
    const nice = [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000].find((v) => v >= span / 6) || 5000;
    const sb = $("l-scale"), sx = x0 + 0.04 * (x1 - x0), sy = -(y0 + 0.05 * (y1 - y0));
    el("line", { x1: sx, y1: sy, x2: sx + nice, y2: sy, class: "scale" }, sb);
    el("text", { x: sx, y: sy - unit }, sb).textContent = `${nice} m`;
    // fault buttons
    const sel = $("fault-name");
    for (const f of s.faults || []) {
      const opt = document.createElement("option");
      opt.value = f.fault; opt.textContent = f.fault; opt.title = f.doc;
      sel.appendChild(opt);
    }
  }

  // ---------------------------------------------------------------------------------------------------- state
  function drawState(st) {
    const u = st.uav, mk = $("uav");
    if (u) {
      mk.style.display = "";
      mk.setAttribute("transform", `translate(${u.east.toFixed(2)},${(-u.north).toFixed(2)}) rotate(${u.yaw_deg.toFixed(1)})`);
      mk.dataset.east = u.east; mk.dataset.north = u.north; mk.dataset.t = u.t;
    }
    const tl = $("target-line");
    if (u && st.target) {
      tl.style.display = "";
      tl.setAttribute("x1", u.east); tl.setAttribute("y1", -u.north);
      tl.setAttribute("x2", st.target[0]); tl.setAttribute("y2", -st.target[1]);
    } else tl.style.display = "none";
    if (mode === "live") {
      if (st.track && st.track.length) appendTrack(st.track);
    } else {
      const tkey = track.length ? `${track.length}:${track[track.length - 1][0]}` : "";
      if (tkey !== drawn.track) {  // playback: the track up to the slider's time
        $("track").setAttribute("points", track.map((p) => `${p[1]},${-p[2]}`).join(" "));
        drawn.track = tkey;
      }
    }
    if (st.ues !== undefined) lastUes = st.ues || [];  // the server sends them only when they changed
    if (st.truth !== undefined) lastTruth = st.truth || [];
    if (st.ues !== undefined || st.truth !== undefined || drawn.ues === null) {
      const ukey = JSON.stringify([lastUes.map((u) => [u.id, u.found, u.n, u.mean_shift, u.path_loss, u.ellipse]),
        lastTruth]);
      if (ukey !== drawn.ues) { drawUes(lastUes, lastTruth); drawn.ues = ukey; }
      drawGamma();
    }
    const s = st.status || {};
    $("st-phase").textContent = s.phase || "-";
    $("st-mission").textContent = fmtT(s.mission_t);
    $("st-sim").textContent = fmtT(s.sim_t);
    $("st-rtf").textContent = s.rtf ? `${s.rtf.toFixed(1)}×` : "-";
    const b = s.battery;
    $("st-batt").textContent = b ? `${fmt(b.voltage_v, 2, " V")} ${fmt(b.remaining_pct, 0, " %")} sag ${fmt(b.sag_v, 2, " V")}` : "-";
    const mv = s.mavlink || {};
    $("st-mav").textContent = mv.connected === false ? "no link" : `${mv.mode || "?"} ${mv.armed ? "armed" : "disarmed"}`;
    const gn = s.gnss;
    $("st-gnss").textContent = gn ? `${gn.fix} (${gn.satellites} sats)` : "-";
    if (mode === "live" && s.ended) setConn("ended", "run ended");
  }

  // the flown track, live: points appended to the polyline's own list (no re-parse of the whole track per update)
  function appendTrack(points) {
    const poly = $("track"), list = poly.points, svg = $("map");
    for (const p of points) {
      track.push(p);
      const q = svg.createSVGPoint(); q.x = p[1]; q.y = -p[2];
      list.appendItem(q);
    }
    if (track.length > TRACK_MAX) {  // thin the older half: every other point
      const half = track.length >> 1;
      track = track.slice(0, half).filter((_, i) => i % 2 === 0).concat(track.slice(half));
      poly.setAttribute("points", track.map((p) => `${p[1]},${-p[2]}`).join(" "));
    }
  }

  // per UE, its γ map (the identification metric over the area: each cell's largest γ̂, dB below the UE's best)
  function gammaColour(rel) {  // rel in [0, 1]: 0 = GAMMA_RANGE_DB below the best, 1 = the best
    const h = 240 - 240 * rel;
    return `hsl(${h.toFixed(0)}, 90%, ${(35 + 20 * rel).toFixed(0)}%)`;
  }

  function gammaOptions(ids) {
    const sel = $("gamma-ue"), have = new Set([...sel.options].map((o) => o.value));
    for (const id of ids) {
      if (have.has(id)) continue;
      const opt = document.createElement("option");
      opt.value = id; opt.textContent = id;
      sel.appendChild(opt);
    }
  }

  function drawGamma() {
    const sel = $("gamma-ue"), id = sel.value, layer = $("l-gamma");
    gammaOptions(lastUes.filter((u) => u.gamma).map((u) => u.id));
    const u = lastUes.find((x) => x.id === id), g = u && u.gamma;
    const key = g ? `${id}:${g.cells.length}:${g.cells.reduce((a, c) => a + c[2], 0).toFixed(1)}` : `${id}:-`;
    if (key === drawn.gamma) return;
    drawn.gamma = key;
    layer.replaceChildren();
    $("gamma-legend").textContent = "";
    if (!g || !g.cells.length) return;
    const best = Math.max(...g.cells.map((c) => c[2])), c = g.cell_m;
    for (const [i, j, v] of g.cells) {
      const rel = Math.max(0, Math.min(1, 1 + (v - best) / GAMMA_RANGE_DB));
      const r = el("rect", { x: g.east0 + i * c, y: -(g.north0 + (j + 1) * c), width: c, height: c,
        fill: gammaColour(rel), class: "gamma-cell" }, layer);
      r.dataset.g = v;
    }
    $("gamma-legend").textContent = `${id}: ${g.cells.length} cells, best γ ${best.toFixed(1)} dB (blue: ${GAMMA_RANGE_DB} dB below)`;
  }

  function drawUes(ues, truth) {
    const layer = $("l-ues"), tlayer = $("l-truth"), tbody = document.querySelector("#ue-table tbody");
    layer.replaceChildren(); tlayer.replaceChildren(); tbody.replaceChildren();
    const truthBy = {};
    for (const t of truth) truthBy[t.id] = t;
    for (const t of truth) {
      const g = el("g", { class: "truth-ue", "data-ue": t.id }, tlayer);
      el("circle", { cx: t.east, cy: -t.north, r: 0.9 * unit, class: "truth-pt" }, g);
      el("text", { x: t.east + unit, y: -t.north - unit }, g).textContent = `${t.id} true`;
    }
    for (const e of ues) {
      const est = e.path_loss || e.mean_shift;
      const g = el("g", { class: "ue-est", "data-ue": e.id, "data-n": e.n }, layer);
      if (e.path_loss && e.ellipse) {
        el("ellipse", { cx: e.path_loss[0], cy: -e.path_loss[1], rx: e.ellipse.a, ry: Math.max(e.ellipse.b, 0.05),
          transform: `rotate(${-e.ellipse.angle_deg} ${e.path_loss[0]} ${-e.path_loss[1]})`, class: "ellipse" }, g);
      }
      if (e.mean_shift) {
        const [x, y] = e.mean_shift, r = 0.9 * unit;
        el("path", { d: `M${x - r},${-y - r}L${x + r},${-y + r}M${x - r},${-y + r}L${x + r},${-y - r}`, class: "ms" }, g);
      }
      if (e.path_loss) el("circle", { cx: e.path_loss[0], cy: -e.path_loss[1], r: 0.8 * unit, class: "est" }, g);
      if (est) el("text", { x: est[0] + 1.2 * unit, y: -est[1] + 0.8 * unit }, g).textContent = `${e.id} (${e.n})`;
      const t = truthBy[e.id];
      let err = null;
      if (t && est) {
        err = Math.hypot(est[0] - t.east, est[1] - t.north);
        el("line", { x1: est[0], y1: -est[1], x2: t.east, y2: -t.north, class: "err-line" }, tlayer);
      }
      const tr = document.createElement("tr");
      tr.dataset.ue = e.id;
      tr.innerHTML = `<td>${e.id}</td><td>${e.found ? "yes" : "no"}</td><td>${e.n}</td>` +
        `<td>${est ? `${est[0].toFixed(1)}, ${est[1].toFixed(1)}` : "-"}</td>` +
        `<td>${e.ellipse ? `${e.ellipse.a.toFixed(1)}×${e.ellipse.b.toFixed(1)} m` : "-"}</td>` +
        `<td class="truth-col">${err === null ? "-" : err.toFixed(1) + " m"}</td>`;
      tbody.appendChild(tr);
    }
  }

  function evText(ev) {
    const d = ev.detail || {}, p = d.params || {};
    const extra = Object.entries(p).map(([k, v]) => `${k}=${v}`).concat(
      Object.entries(d).filter(([k]) => k !== "params").map(([k, v]) => `${k}=${typeof v === "object" ? JSON.stringify(v) : v}`));
    return `${fmtT(ev.t).padStart(9)}  ${ev.kind} ${ev.name} (${ev.source})${extra.length ? ": " + extra.join(", ") : ""}`;
  }

  function drawTimeline(list, tNow, tEnd) {
    const ol = $("timeline-list"), bar = $("timeline-bar");
    ol.replaceChildren(); bar.replaceChildren();
    const T = Math.max(tEnd || 0, tNow || 0, 1);
    const colour = TICK;
    for (let i = list.length - 1; i >= Math.max(0, list.length - LIST_MAX); i--) {
      const ev = list[i], li = document.createElement("li");
      li.className = `ev k-${ev.kind}` + (tNow !== null && ev.t > tNow ? " future" : "");
      li.dataset.kind = ev.kind; li.dataset.name = ev.name;
      li.textContent = evText(ev);
      ol.appendChild(li);
    }
    for (const ev of list) {
      if (!colour[ev.kind]) continue;
      const x = 1000 * ev.t / T;
      const r = el("rect", { x: x - 1, y: 2, width: 2, height: 20, fill: colour[ev.kind] }, bar);
      el("title", {}, r).textContent = evText(ev);
    }
    if (tNow !== null) el("rect", { x: 1000 * tNow / T - 0.5, y: 0, width: 1.5, height: 24, fill: "#fff", id: "tl-now" }, bar);
  }
  const TICK = { fault_start: "#ff8a7a", fault_end: "#f5c070", operator: "#7fd4ff", phase: "#9fe39f", failsafe: "#ff5050", mode: "#d8b4ff" };

  // live: only the new entries are added (list items prepended, ticks appended) on a fixed time scale
  function appendTimeline(newEvents, tNow) {
    const ol = $("timeline-list"), bar = $("timeline-bar");
    const T = Math.max(scene.time_limit_s || 0, tNow || 0, 1);
    if (drawn.tlT !== null && T > drawn.tlT * 1.0001) { drawTimeline(events, null, T); drawn.tlT = T; return; }
    drawn.tlT = T;
    for (const ev of newEvents) {
      const li = document.createElement("li");
      li.className = `ev k-${ev.kind}`;
      li.dataset.kind = ev.kind; li.dataset.name = ev.name;
      li.textContent = evText(ev);
      ol.insertBefore(li, ol.firstChild);
      if (TICK[ev.kind]) {
        const r = el("rect", { x: 1000 * ev.t / T - 1, y: 2, width: 2, height: 20, fill: TICK[ev.kind] }, bar);
        el("title", {}, r).textContent = evText(ev);
      }
    }
    while (ol.childElementCount > LIST_MAX) ol.removeChild(ol.lastChild);
    while (bar.childElementCount > EVENTS_MAX) bar.removeChild(bar.firstChild);
    let now = $("tl-now");
    if (!now) now = el("rect", { y: 0, width: 1.5, height: 24, fill: "#fff", id: "tl-now" }, bar);
    now.setAttribute("x", 1000 * (tNow || 0) / T - 0.5);
  }

  function setConn(cls, text) {
    const c = $("conn");
    c.className = `conn ${cls}`; c.textContent = text;
  }

  // ---------------------------------------------------------------------------------------------------- live
  // a task posted from a frame callback runs once that frame's rendering (style, layout, paint) is done
  function afterPaint(cb) {
    const ch = new MessageChannel();
    ch.port1.onmessage = () => { ch.port1.close(); cb(); };
    ch.port2.postMessage(0);
  }

  function live() {
    mode = "live";
    let last = null;
    const es = new EventSource("api/stream");
    es.onopen = () => setConn("live", "live");
    es.onerror = () => {
      if (last && last.status && last.status.ended) setConn("ended", "run ended — connection closed");
      else setConn("lost", "connection lost — reconnecting…");
    };
    // Coalesced per animation frame: every message is parsed as it comes, the page draws once per frame with
    // the newest state and all the track points and timeline entries that arrived since the last frame.
    let pending = null, queued = [], frameAsked = false;
    const frame = () => {
      frameAsked = false;
      const st = pending, got = queued;
      pending = null; queued = [];
      if (!st) return;
      drawState(st);
      if (st.reset) { $("timeline-list").replaceChildren(); $("timeline-bar").replaceChildren(); drawn.tlT = null; }
      const fresh = st.events;
      for (const e of fresh) events.push(e);
      if (events.length > EVENTS_MAX) events.splice(0, events.length - EVENTS_MAX);
      appendTimeline(fresh, st.status.sim_t);
      stats.frames++;
      afterPaint(() => {  // drawn: server state time → this frame painted
        const now = Date.now();
        for (const g of got) {
          stats.latencies.push(now - g.wall_ms);  // the whole way
          stats.server.push(g.sent_ms - g.wall_ms);  // waiting in the server
          stats.transit.push(g.received - g.sent_ms);  // socket and the browser's event loop
        }
        for (const k of ["latencies", "server", "transit"]) if (stats[k].length > LAT_MAX) stats[k].splice(0, stats[k].length - LAT_MAX);
      });
    };
    es.addEventListener("state", (m) => {
      const received = Date.now();
      const st = JSON.parse(m.data);
      if (st.reset) {
        track = []; events = []; lastUes = []; lastTruth = []; drawn.ues = null;
        $("track").setAttribute("points", "");
        pending = null;
      }
      if (!$("conn").classList.contains("live") && !st.status.ended) setConn("live", "live");
      if (pending) {  // merge into the state not yet drawn
        st.track = pending.track.concat(st.track);
        st.events = pending.events.concat(st.events);
        if (st.ues === undefined && pending.ues !== undefined) st.ues = pending.ues;
        if (st.truth === undefined && pending.truth !== undefined) st.truth = pending.truth;
        st.reset = st.reset || pending.reset;
      }
      pending = st;
      queued.push({ wall_ms: st.wall_ms, sent_ms: st.sent_ms, received });
      last = st;
      stats.updates++; stats.lastSeq = st.seq;
      if (!frameAsked) { frameAsked = true; requestAnimationFrame(frame); }
    });
  }

  async function post(url, body) {
    const r = $("reply");
    try {
      const res = await fetch(url, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
      const j = await res.json();
      r.className = j.ok ? "reply" : "reply err";
      r.textContent = j.ok ? (j.action ? `sent ${j.action}` : `fault ${j.event ? j.event.fault : ""} scheduled`) : j.error;
    } catch (err) { r.className = "reply err"; r.textContent = String(err); }
  }

  function wireButtons() {
    for (const b of document.querySelectorAll("#controls button[data-action]")) {
      b.onclick = () => post("api/command", { action: b.dataset.action });
    }
    $("btn-fault").onclick = () => {
      const params = {};
      for (const kv of $("fault-params").value.split(/\s+/).filter(Boolean)) {
        const [k, v] = kv.split("=");
        params[k] = v !== undefined && v !== "" && !Number.isNaN(Number(v)) ? Number(v) : v;
      }
      const body = { fault: $("fault-name").value, params };
      const d = Number($("fault-duration").value);
      if (d > 0) body.duration_s = d;
      post("api/fault", body);
    };
    const layer = (id, target) => {
      const cb = $(id);
      const apply = () => {
        $(target).style.display = cb.checked ? "" : "none";
        if (id === "layer-truth") document.body.classList.toggle("truth", cb.checked);
      };
      cb.onchange = apply; apply();
    };
    layer("layer-truth", "l-truth"); layer("layer-track", "l-track"); layer("layer-planned", "l-planned");
    layer("layer-basemap", "l-basemap");
    $("gamma-ue").onchange = () => { drawn.gamma = null; drawGamma(); };
  }

  // ---------------------------------------------------------------------------------------------------- playback
  function bisect(ts, t) {  // last index with ts[i] <= t (-1 if none)
    let lo = 0, hi = ts.length - 1, ans = -1;
    while (lo <= hi) { const mid = (lo + hi) >> 1; if (ts[mid] <= t) { ans = mid; lo = mid + 1; } else hi = mid - 1; }
    return ans;
  }
  const at = (series, t) => { const i = bisect(series.map((x) => x.t), t); return i >= 0 ? series[i] : null; };

  function gammaAt(t) {  // each UE's γ map at t from its history of new cell maxima (tools.view_playback)
    const G = rec.gamma;
    if (!G) return {};
    const out = {};
    for (const id in G.ues) {
      const h = G.ues[id], n = bisect(h.t, t) + 1;
      if (n <= 0) continue;
      const cells = new Map();
      for (let q = 0; q < n; q++) cells.set(h.k[q], h.g[q]);
      out[id] = { east0: G.grid.east0, north0: G.grid.north0, cell_m: G.grid.cell_m,
        cells: [...cells].map(([k, g]) => [k % G.grid.nx, Math.floor(k / G.grid.nx), g]) };
    }
    return out;
  }

  function frameAt(t) {
    const U = rec.uav, i = bisect(U.t, t);
    const uav = i >= 0 ? { t: U.t[i], east: U.east[i], north: U.north[i], up: U.up[i], yaw_deg: U.yaw_deg[i] } : null;
    track = [];
    for (let k = 0; k <= i; k += rec.track_stride || 1) track.push([U.t[k], U.east[k], U.north[k]]);
    if (i >= 0) track.push([U.t[i], U.east[i], U.north[i]]);
    const gm = gammaAt(t);
    const est = at(rec.estimates, t), ph = at(rec.phases, t), md = at(rec.modes, t), gn = at(rec.gnss, t);
    const bi = i >= 0 ? i : 0;
    const tgt = at(rec.targets || [], t);
    return {
      uav, ues: (est ? est.ues : []).map((u) => ({ ...u, gamma: gm[u.id] }))
        .concat(Object.keys(gm).filter((id) => !(est && est.ues.some((u) => u.id === id)))
          .map((id) => ({ id, found: false, n: 0, mean_shift: null, path_loss: null, ellipse: null, gamma: gm[id] }))), truth: rec.truth.map((u) => { const j = Math.max(0, bisect(u.t, t)); return { id: u.id, east: u.east[j], north: u.north[j] }; }),
      target: tgt ? tgt.target : null,
      status: { phase: ph ? ph.phase : "-", mission_t: null, sim_t: t, rtf: null,
        battery: U.t.length ? { voltage_v: U.battery_voltage[bi], remaining_pct: U.battery_pct[bi], sag_v: U.sag_v[bi] } : null,
        mavlink: md ? { connected: true, mode: md.mode, armed: md.armed } : {}, gnss: gn ? gn.gnss : null },
    };
  }

  function playback(r) {
    mode = "playback"; rec = r;
    setConn("playback", r.debrief ? "debrief" : "playback");
    $("controls").style.display = "none";
    $("playback").style.display = "";
    const sl = $("slider");
    sl.max = r.t_end; sl.step = 0.1;
    let playing = false, lastWall = 0;
    const show = (t) => {
      sl.value = t;
      $("pb-time").textContent = `${Number(t).toFixed(1)} / ${r.t_end.toFixed(1)} s`;
      drawState(frameAt(Number(t)));
      drawTimeline(r.events, Number(t), r.t_end);
    };
    window.viewSeek = show;
    sl.oninput = () => show(Number(sl.value));
    const tick = (now) => {
      if (!playing) return;
      const dt = (now - lastWall) / 1000 * Number($("speed").value);
      lastWall = now;
      let t = Number(sl.value) + dt;
      if (t >= r.t_end) { t = r.t_end; playing = false; $("btn-play").textContent = "Play"; }
      show(t);
      requestAnimationFrame(tick);
    };
    $("btn-play").onclick = () => {
      playing = !playing;
      $("btn-play").textContent = playing ? "Pause" : "Play";
      if (playing) { lastWall = performance.now(); requestAnimationFrame(tick); }
    };
    show(r.initial_t !== undefined ? r.initial_t : r.t_end);
  }

  // ---------------------------------------------------------------------------------------------------- start
  async function start() {
    wireButtons();
    if (window.VIEW_RECORDING) {  // a debrief file: everything inlined
      drawScene(window.VIEW_RECORDING.scene);
      playback(window.VIEW_RECORDING);
      return;
    }
    try {
      drawScene(await (await fetch("api/scene")).json());
    } catch (err) { setConn("lost", "no server"); return; }
    const m = await (await fetch("api/mode")).json();
    if (m.mode === "playback") playback(await (await fetch("api/recording")).json()); else live();
  }
  start();
})();
