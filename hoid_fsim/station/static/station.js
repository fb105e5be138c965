// hoid-fsim monitoring station: WebSocket frames -> per-station traces drawn with uPlot.
// Read-only. Exposes window.hoidStats (frames drawn, fps, sample -> screen delays) for tests.
(function () {
  "use strict";
  const VIEW_S = 30, HIST_S = 60, MAX_FPS = 30, STALE_S = 1.0, MAX_SHOWN = 4;
  const EST = ["Ke", "Kedot", "wnm", "zeta_nm", "tau"];
  const stations = {};           // id -> station state
  let selected = null;           // Set of ids, or null = automatic (first MAX_SHOWN)
  let lastMsg = 0, ws = null, connected = false, info = {};
  const stats = window.hoidStats = { frames: 0, fps: 0, lat: [], msgs: 0, reconnects: 0 };
  try { const s = JSON.parse(localStorage.getItem("hoid-selected")); if (Array.isArray(s)) selected = new Set(s); } catch (e) {}

  const $ = (sel, el) => (el || document).querySelector(sel);
  const fmt = (v, nd) => (v === null || v === undefined || !isFinite(v)) ? "–" : Number(v).toFixed(nd === undefined ? 3 : nd);

  // ---------------------------------------------------------------- data
  function newStation(id) {
    return { id, loop: { t: [], e: [], u: [] }, est: { t: [], Ke: [], Kedot: [], wnm: [], zeta_nm: [], tau: [], status: [] },
             det: {}, detKinds: {}, alerts: [], events: [], pushes: [], now: {}, dirty: true, el: null, charts: null,
             sig: "", stamp: null, rxLocal: performance.now() };
  }
  function reset(S) {
    for (const k of Object.keys(S.loop)) S.loop[k] = [];
    for (const k of Object.keys(S.est)) S.est[k] = [];
    S.det = {}; S.detKinds = {}; S.alerts = []; S.events = []; S.pushes = [];
  }
  function trim(cols, tmin) {
    const t = cols.t; let i = 0;
    while (i < t.length && t[i] < tmin) i++;
    if (i > 0) for (const k of Object.keys(cols)) cols[k].splice(0, i);
  }
  function ingest(id, f) {
    const S = stations[id] || (stations[id] = newStation(id));
    if (f.reset) reset(S);
    for (const r of f.loop || []) { S.loop.t.push(r[0]); S.loop.e.push(r[1]); S.loop.u.push(r[2]); if (r[3]) S.stamp = r[3]; }
    const detRows = {};
    for (const [name, rows] of Object.entries(f.det || {})) {
      const m = new Map(); for (const r of rows) m.set(r[0], r); detRows[name] = m;
    }
    for (const [name, d] of Object.entries(f.now && f.now.det || {})) S.detKinds[name] = d.kind;
    for (const name of Object.keys(S.detKinds)) {
      if (!S.det[name]) S.det[name] = { a: S.est.t.map(() => null), b: S.est.t.map(() => null), c: S.est.t.map(() => null) };
    }
    for (const r of f.est || []) {
      S.est.t.push(r[0]); EST.forEach((k, j) => S.est[k].push(r[j + 1])); S.est.status.push(r[6]);
      for (const name of Object.keys(S.det)) {
        const d = detRows[name] && detRows[name].get(r[0]);
        S.det[name].a.push(d ? d[1] : null); S.det[name].b.push(d ? d[2] : null);
        S.det[name].c.push(d ? (typeof d[3] === "boolean" ? (d[3] ? 1 : 0) : d[3]) : null);
      }
    }
    S.alerts.push(...(f.alerts || [])); S.events.push(...(f.events || [])); S.pushes.push(...(f.pushes || []));
    if (S.alerts.length > 500) S.alerts.splice(0, S.alerts.length - 500);
    if (f.now) S.now = f.now;
    const tmax = S.loop.t.length ? S.loop.t[S.loop.t.length - 1] : 0;
    trim(S.loop, tmax - HIST_S);
    const n0 = S.est.t.length; trim(S.est, tmax - HIST_S); const cut = n0 - S.est.t.length;
    if (cut > 0) for (const d of Object.values(S.det)) { d.a.splice(0, cut); d.b.splice(0, cut); d.c.splice(0, cut); }
    S.rxLocal = performance.now();
    S.dirty = true;
  }

  // ---------------------------------------------------------------- charts
  function markers(S, labels) {
    return (u) => {
      const ctx = u.ctx, { top, height } = u.bbox;
      const line = (t, color, dash, label, row) => {
        const x = u.valToPos(t, "x", true);
        if (x < u.bbox.left || x > u.bbox.left + u.bbox.width) return;
        ctx.save(); ctx.strokeStyle = color; ctx.lineWidth = 2 * devicePixelRatio; ctx.setLineDash(dash);
        ctx.beginPath(); ctx.moveTo(x, top); ctx.lineTo(x, top + height); ctx.stroke();
        if (label && labels) { ctx.fillStyle = color; ctx.font = `${11 * devicePixelRatio}px sans-serif`; ctx.fillText(label, x + 3, top + (11 + 12 * (row || 0)) * devicePixelRatio); }
        ctx.restore();
      };
      for (const ev of S.events) if (ev.kind === "change" && isFinite(ev.t)) line(ev.t, "#8b949e", [6, 4], "change", 0);
      for (const t of S.pushes) line(t, "#58a6ff", [], "push", 1);
      for (const a of S.alerts) if (a.kind === "adaptation" && a.state !== "settled") {
        if (isFinite(a.t_d)) line(a.t_d, "#f85149", [2, 3], null);
        if (isFinite(a.t_alarm)) line(a.t_alarm, "#f85149", [], a.detector, 2);
      }
    };
  }
  function xRange(S) {
    return () => { const t = S.loop.t, hi = t.length ? t[t.length - 1] : VIEW_S; return [Math.max(hi - VIEW_S, t.length ? t[0] : 0), Math.max(hi, 1)]; };
  }
  // y range from the visible window's 1st-99th percentile (the estimator's start-up transient
  // would otherwise flatten every trace), padded; NaN-free
  function robust(S, keys) {
    return () => {
      const t = S.est.t; if (!t.length) return [0, 1];
      const hi = S.loop.t.length ? S.loop.t[S.loop.t.length - 1] : t[t.length - 1], lo = hi - VIEW_S;
      const v = [];
      for (const k of keys) { const a = typeof k === "function" ? k() : S.est[k]; if (!a) continue;
        for (let i = t.length - 1, step = Math.max(1, Math.floor(t.length / 1500)); i >= 0 && t[i] >= lo; i -= step) { const x = a[i]; if (x !== null && isFinite(x)) v.push(x); } }
      if (v.length < 3) return [0, 1];
      v.sort((a, b) => a - b);
      let a = v[Math.floor(0.01 * (v.length - 1))], b = v[Math.ceil(0.99 * (v.length - 1))];
      if (b - a < 1e-9) { a -= 0.5 * Math.abs(a) + 1e-3; b += 0.5 * Math.abs(b) + 1e-3; }
      const pad = 0.12 * (b - a); return [a - pad, b + pad];
    };
  }
  function chart(S, el, series, extra, labels) {
    const axes = [{ stroke: "#8a94a6", grid: { stroke: "#232b38" }, space: 40 }, { stroke: "#8a94a6", grid: { stroke: "#232b38" }, size: 52, space: 18 }];
    const opts = Object.assign({
      width: el.clientWidth || 600, height: 120, series: [{ label: "t [s]" }, ...series], axes,
      scales: { x: { time: false, range: xRange(S) } }, cursor: { drag: { x: false, y: false } },
      legend: { live: false }, hooks: { draw: [markers(S, labels)] },
    }, extra || {});
    if (extra && extra.axes) opts.axes = [axes[0], ...extra.axes];
    return new uPlot(opts, [[]].concat(series.map(() => [])), el);
  }
  function buildCharts(S) {
    const box = $(".charts", S.el); box.innerHTML = "";
    if (S.charts) for (const c of Object.values(S.charts)) c && c.destroy && c.destroy();
    const mk = (title) => { const t = document.createElement("div"); t.className = "ctitle"; t.textContent = title; box.appendChild(t);
                            const d = document.createElement("div"); d.className = "chart"; box.appendChild(d); return d; };
    const C = {};
    C.loop = chart(S, mk("tracking error e [deg] and stick u"), [
      { label: "e", stroke: "#58a6ff", width: 1.3 }, { label: "u x10", stroke: "#f0883e", width: 1 }], null, true);
    const bands = Object.keys(S.detKinds).filter(n => S.detKinds[n] === "band");
    const gs = [{ label: "Ke", stroke: "#3fb950", width: 1.5 }, { label: "Kedot", stroke: "#d2a8ff", width: 1.5 }];
    const bandDefs = [];
    for (const n of bands) {
      gs.push({ label: n + " +d", stroke: "rgba(210,168,255,0.55)", dash: [4, 3], width: 1 },
              { label: n + " -d", stroke: "rgba(210,168,255,0.55)", dash: [4, 3], width: 1 });
      bandDefs.push({ series: [gs.length - 1, gs.length], fill: "rgba(210,168,255,0.10)" });
    }
    C.gains = chart(S, mk("pilot gains Ke, Kedot (online RLS-ARX) with detector bands"), gs,
      { bands: bandDefs, scales: { x: { time: false, range: xRange(S) }, y: { range: robust(S, ["Ke", "Kedot"]) } } });
    C.nms = chart(S, mk("neuromuscular: wnm [rad/s] (left), zeta_nm (right)"), [
      { label: "wnm", stroke: "#f778ba", width: 1.3, scale: "w" }, { label: "zeta_nm", stroke: "#79c0ff", width: 1.3, scale: "z" }],
      { scales: { x: { time: false, range: xRange(S) }, w: { range: robust(S, ["wnm"]) }, z: { range: robust(S, ["zeta_nm"]) } },
        axes: [{ scale: "w", stroke: "#8a94a6", grid: { stroke: "#232b38" }, size: 52, space: 18 }, { scale: "z", side: 1, stroke: "#8a94a6", grid: { show: false }, size: 40, space: 18 }] });
    const ds = [], names = Object.keys(S.detKinds).sort();
    for (const n of names) {
      if (S.detKinds[n] === "cusum") ds.push({ label: n + " stat / h", stroke: "#ffa657", width: 1.5, scale: "s" });
      else ds.push({ label: n + " level", stroke: "#a5d6ff", width: 1.5, scale: "lvl", paths: uPlot.paths.stepped({ align: 1 }) });
    }
    if (ds.length) C.det = chart(S, mk("detectors: CUSUM statistic / threshold (left, alarm at 1, shown up to 3); band level 0 inside / 1 outside / 2 outside > dT (right)"), ds,
      { scales: { x: { time: false, range: xRange(S) }, s: { range: [0, 3.05] }, lvl: { range: [0, 2.3] } },
        axes: [{ scale: "s", stroke: "#8a94a6", grid: { stroke: "#232b38" }, size: 52, splits: () => [0, 1, 2, 3] },
               { scale: "lvl", side: 1, stroke: "#8a94a6", grid: { show: false }, size: 30, splits: () => [0, 1, 2] }] });
    S.charts = C; S.sig = names.join(",") + "|" + bands.join(",");
    if (!S.ro) {
      S.ro = new ResizeObserver(() => { const w = box.clientWidth; if (S.charts && w > 0 && w !== S.w) {
        S.w = w; for (const ch of Object.values(S.charts)) ch && ch.setSize({ width: w, height: 120 }); } });
      S.ro.observe(box);
    }
  }
  function setData(S) {
    const C = S.charts, L = S.loop, E = S.est;
    C.loop.setData([L.t, L.e, L.u.map(v => v === null ? null : 10 * v)]);
    const g = [E.t, E.Ke, E.Kedot];
    for (const n of Object.keys(S.detKinds).filter(n => S.detKinds[n] === "band")) {
      const d = S.det[n]; if (!d) { g.push(E.t.map(() => null), E.t.map(() => null)); continue; }
      g.push(d.a.map((c, i) => c === null || d.b[i] === null ? null : c + d.b[i]), d.a.map((c, i) => c === null || d.b[i] === null ? null : c - d.b[i]));
    }
    C.gains.setData(g);
    C.nms.setData([E.t, E.wnm, E.zeta_nm]);
    if (C.det) {
      const dd = [E.t];
      for (const n of Object.keys(S.detKinds).sort()) {
        const d = S.det[n] || { a: [], b: [], c: [] };
        if (S.detKinds[n] === "cusum") dd.push(d.a.map((v, i) => v === null || !d.b[i] ? null : Math.min(v / d.b[i], 3)));
        else dd.push(d.c);
      }
      C.det.setData(dd);
    }
  }

  // ---------------------------------------------------------------- panels
  function panel(S) {
    const el = document.createElement("section");
    el.className = "station"; el.dataset.station = S.id;
    el.innerHTML = `<div class="shead"><span class="sid"></span><span class="scen"></span><span class="badge"></span><span class="scen tnow"></span><span class="mon"></span></div>
      <div class="kpis">
        <div class="kpi"><small>RMS(e) window</small><b class="rms-window">–</b></div>
        <div class="kpi"><small>RMS(e) last 10 s</small><b class="rms-recent">–</b></div>
        <div class="kpi"><small>samples</small><b class="samples">0</b></div>
        <div class="kpi dets"><small>detections</small><b class="detsum">none</b></div>
      </div>
      <div class="charts"></div>
      <div class="lower"><table class="est"><tr><th>estimate</th>${EST.map(k => `<th style="text-align:right">${k}</th>`).join("")}<th>status</th></tr>
        <tr><th>now</th>${EST.map(k => `<td class="est-${k}">–</td>`).join("")}<td class="est-status">–</td></tr></table>
        <ul class="alerts"></ul></div>`;
    $(".sid", el).textContent = S.id;
    S.el = el;
    return el;
  }
  function updatePanel(S, nowLocal) {
    const n = S.now || {};
    const age = (n.age_s === null || n.age_s === undefined) ? null : n.age_s + (nowLocal - S.rxLocal) / 1000;
    const stale = !connected || age === null || (age > STALE_S && !n.ended);
    S.el.classList.toggle("stale", stale);
    const b = $(".badge", S.el);
    if (n.ended && connected) { b.className = "badge ended"; b.textContent = "run ended"; }
    else if (stale) { b.className = "badge stale"; b.textContent = age === null ? "NO DATA" : `STALE ${age.toFixed(1)} s`; }
    else { b.className = "badge live"; b.textContent = "live"; }
    $(".scen", S.el).textContent = `${n.scenario || "?"} · run ${n.run || "?"}`;
    $(".tnow", S.el).textContent = n.t === null || n.t === undefined ? "" : `t = ${fmt(n.t, 2)} s`;
    $(".rms-window", S.el).textContent = n.rms_window === null || n.rms_window === undefined ? "–" : `${fmt(n.rms_window, 2)}°`;
    $(".rms-recent", S.el).textContent = n.rms_recent === null || n.rms_recent === undefined ? "–" : `${fmt(n.rms_recent, 2)}°`;
    $(".samples", S.el).textContent = n.samples || 0;
    const mo = n.monitor, me = $(".mon", S.el);
    me.textContent = mo ? `monitor: ${mo.accepted} accepted · ${mo.rejected} rejected · ${mo.missing} missing` : "";
    me.className = "mon" + (mo && (mo.rejected || mo.missing) ? " warn" : "");
    const e = n.est || {};
    for (const k of EST) $(".est-" + k, S.el).textContent = fmt(e[k], k === "tau" ? 2 : 4);
    const st = $(".est-status", S.el); st.textContent = e.status || "–"; st.className = "est-status " + (e.status === "OK" ? "status-OK" : "status-bad");
    // every detection of the flight: the raised adaptation alerts (a re-arming detector has
    // one per change), else the detectors' latched alarms (a monitor of schema v1)
    const raised = S.alerts.filter(a => a.kind === "adaptation" && a.state !== "settled");
    let dets = raised.map(a => `${a.detector} ${fmt(a.t_d, 1)}s`);
    if (!dets.length) dets = Object.entries(n.det || {}).filter(([, d]) => d.alarm).map(([k, d]) => `${k} ${fmt(d.t_d, 1)}s`);
    const shown = dets.length > 6 ? [`${dets.length} detections`, ...dets.slice(-5)] : dets;
    $(".detsum", S.el).textContent = shown.length ? shown.join(", ") : "none";
    $(".dets", S.el).classList.toggle("alarm", dets.length > 0);
    const ul = $(".alerts", S.el);
    if (ul.childElementCount !== S.alerts.length) {
      ul.innerHTML = "";
      for (const a of S.alerts.slice().reverse()) {
        const li = document.createElement("li"); li.className = a.severity || "info";
        li.innerHTML = `<span class="at"></span><span class="tx"></span>`;
        $(".at", li).textContent = isFinite(a.t) && a.t !== null ? `${fmt(a.t, 2)} s` : "";
        $(".tx", li).textContent = a.text || a.kind; ul.appendChild(li);
      }
    }
  }
  function shownIds() {
    const ids = Object.keys(stations).sort();
    if (selected === null) return ids.slice(0, MAX_SHOWN);
    return ids.filter(i => selected.has(i));
  }
  function renderPicker() {
    const ids = Object.keys(stations).sort(), box = $("#picker"), shown = new Set(shownIds());
    if (box.dataset.ids === ids.join(",") + "|" + [...shown].join(",")) return;
    box.dataset.ids = ids.join(",") + "|" + [...shown].join(",");
    box.innerHTML = "";
    for (const id of ids) {
      const l = document.createElement("label"), c = document.createElement("input");
      c.type = "checkbox"; c.checked = shown.has(id); c.dataset.station = id;
      c.onchange = () => {
        const s = new Set(shownIds()); c.checked ? s.add(id) : s.delete(id);
        selected = s; localStorage.setItem("hoid-selected", JSON.stringify([...s])); layout();
      };
      l.appendChild(c); l.appendChild(document.createTextNode(" " + id)); box.appendChild(l);
    }
  }
  function layout() {
    const grid = $("#grid"), ids = shownIds();
    $("#empty") && ($("#empty").style.display = Object.keys(stations).length ? "none" : "");
    for (const S of Object.values(stations)) {
      const want = ids.includes(S.id);
      if (want && !S.el) { grid.appendChild(panel(S)); buildCharts(S); S.dirty = true; }
      if (!want && S.el) { for (const c of Object.values(S.charts || {})) c && c.destroy(); if (S.ro) S.ro.disconnect();
                           S.ro = null; S.w = 0; S.el.remove(); S.el = null; S.charts = null; }
    }
    // panels in station order
    const els = ids.map(i => stations[i] && stations[i].el).filter(Boolean);
    if (els.some((el, k) => grid.querySelectorAll(".station")[k] !== el)) for (const el of els) grid.appendChild(el);
    renderPicker();
  }

  // ---------------------------------------------------------------- draw loop
  let lastDraw = 0, fpsCount = 0, fpsT0 = performance.now();
  function draw(ts) {
    requestAnimationFrame(draw);
    if (ts - lastDraw < 1000 / MAX_FPS - 1) return;
    lastDraw = ts;
    const nowLocal = performance.now();
    connected = ws && ws.readyState === 1 && (nowLocal - lastMsg) < 2000;
    const c = $("#conn"); c.className = "conn " + (connected ? "ok" : "bad");
    c.textContent = connected ? "connected" : "connection lost – reconnecting…";
    layout();
    let drew = false;
    for (const S of Object.values(stations)) {
      if (!S.el) continue;
      const sig = Object.keys(S.detKinds).sort().join(",") + "|" + Object.keys(S.detKinds).filter(n => S.detKinds[n] === "band").sort().join(",");
      if (sig !== S.sig) buildCharts(S);
      if (S.dirty) {
        setData(S); S.dirty = false; drew = true;
        if (S.stamp) { stats.lat.push(Date.now() / 1000 - S.stamp); if (stats.lat.length > 5000) stats.lat.shift(); S.stamp = null; }
      }
      updatePanel(S, nowLocal);
    }
    if (drew) { stats.frames++; fpsCount++; }
    if (nowLocal - fpsT0 >= 1000) { stats.fps = fpsCount * 1000 / (nowLocal - fpsT0); fpsCount = 0; fpsT0 = nowLocal;
      $("#fps").textContent = `${stats.fps.toFixed(0)} frames/s`; }
  }

  // ---------------------------------------------------------------- connection
  function connect(delay) {
    const token = new URLSearchParams(location.search).get("token");
    const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws" + (token ? "?token=" + encodeURIComponent(token) : "");
    ws = new WebSocket(url);
    ws.onmessage = (ev) => {
      lastMsg = performance.now(); stats.msgs++;
      const m = JSON.parse(ev.data);
      if (m.type === "snapshot") { info = m.info || {}; for (const k of Object.keys(stations)) if (!(k in m.stations)) stations[k].now = Object.assign({}, stations[k].now, { age_s: null }); 
        $("#mode").textContent = info.mode === "replay" ? `replay of ${info.file} at ${info.speed}x` : "live bus"; }
      for (const [id, f] of Object.entries(m.stations || {})) ingest(id, f);
      const rej = Object.entries(m.rejected || {}).map(([k, v]) => `${k} ${v}`).join(", ");
      $("#rejected").textContent = rej ? `rejected messages: ${rej}` : "";
    };
    ws.onopen = () => { delay = 250; };
    ws.onclose = () => { stats.reconnects++; setTimeout(() => connect(Math.min(delay * 2, 4000)), delay); };
    ws.onerror = () => { try { ws.close(); } catch (e) {} };
  }
  connect(250);
  requestAnimationFrame(draw);
})();
