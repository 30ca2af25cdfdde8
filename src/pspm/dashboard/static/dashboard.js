// pspm live dashboard: frames from the server's WebSocket into uPlot charts; the operator's
// pointer and the controls back to it.  The server checks every message again (and so does
// each side); this page only formats them.
(function () {
  "use strict";
  const QS = window.PSPM_QS || "";
  const WIN = 10.0;                       // seconds of samples shown
  const st = {hello: null, frames: 0, connected: false, retry: 1000, down: false, lastSend: 0,
              last: {}, panels: null, finished: null, userToggle: 0, sentHand: 0, errors: []};
  window.__pspm = st;                     // for the tests (and the curious)
  const $ = (id) => document.getElementById(id);
  const fmt = (v, d = 2) => (v === null || v === undefined || !isFinite(v)) ? "–" : Number(v).toFixed(d);

  // -- charts -----------------------------------------------------------------------------
  const charts = {};
  function chart(id, series, height) {
    const el = $(id);
    const opts = {width: Math.max(520, el.clientWidth || 560), height: height || 190,
                  scales: {x: {time: false}}, legend: {live: false},
                  series: [{label: "t [s]"}].concat(series.map((s) => ({label: s.label, stroke: s.color,
                    width: s.width || 1.5, dash: s.dash, spanGaps: true, points: {show: false}}))),
                  axes: [{}, {size: 55}]};
    const data = [[]].concat(series.map(() => []));
    const u = new uPlot(opts, data, el);
    charts[id] = {u, data, series};
  }
  function pushChart(id, t, cols) {     // cols: per series, values at the times t
    const c = charts[id];
    for (let i = 0; i < t.length; i++) {
      c.data[0].push(t[i]);
      for (let j = 0; j < cols.length; j++) c.data[j + 1].push(cols[j][i]);
    }
    const tmax = c.data[0].length ? c.data[0][c.data[0].length - 1] : 0;
    let k = 0;
    while (k < c.data[0].length && c.data[0][k] < tmax - WIN) k++;
    if (k) c.data.forEach((a) => a.splice(0, k));
  }
  function clearCharts() { Object.values(charts).forEach((c) => c.data.forEach((a) => a.length = 0)); }
  function redraw() { Object.values(charts).forEach((c) => c.u.setData(c.data)); }

  function setup(h) {
    st.hello = h;
    $("scenario").textContent = h.scenario + " · " + h.roles.join(" + ");
    document.title = "pspm · " + h.scenario;
    Object.values(charts).forEach((c) => c.u.destroy());
    for (const k in charts) delete charts[k];
    $("c-pos").innerHTML = $("c-force").innerHTML = $("c-energy").innerHTML = "";
    chart("c-pos", [{label: "x1", color: "#1565c0", width: 2}, {label: "x2", color: "#c62828", width: 2},
      {label: "y1", color: "#90caf9"}, {label: "ȳ1", color: "#1565c0", dash: [4, 3]},
      {label: "y2", color: "#ef9a9a"}, {label: "ȳ2", color: "#c62828", dash: [4, 3]},
      {label: "hand", color: "#2e7d32", dash: [2, 2]}]);
    chart("c-force", [{label: "f1", color: "#1565c0", width: 2}, {label: "f2", color: "#c62828"},
      {label: "−(K1/K2) f2", color: "#6a1b9a", dash: [5, 3]}]);
    chart("c-energy", [{label: "E1", color: "#1565c0", width: 2}, {label: "E2", color: "#c62828", width: 2},
      {label: "Ē1", color: "#90caf9", dash: [6, 4]}, {label: "Ē2", color: "#ef9a9a", dash: [6, 4]},
      {label: "in flight", color: "#ef6c00"}, {label: "margin", color: "#2e7d32"}]);
    $("opmode").textContent = h.mouse ? "· mouse: press to grasp, drag to move, release to let go"
      : "· scripted (operator.phases): the ring is the script's hand reference";
    $("padhint").textContent = h.mouse ? ("The pad spans the master's workspace " + fmtSpan(h) +
      (h.pointer_axes > 1 ? " (2-D pointer: axes 0 and 1)" : "") + ".")
      : "Run with --set operator.mode=mouse to drive the master with the pointer.";
    const pad = $("pad");
    if (h.pointer_axes > 1) { pad.width = 360; pad.height = 360; pad.style.width = "360px"; }
    const ch = h.channel;
    $("dmin").value = fmt(1e3 * ch.delay_min, 0); $("dmax").value = fmt(1e3 * ch.delay_max, 0);
    $("loss").value = ch.loss; $("dup").value = ch.duplicate;
    $("relay").style.display = h.relay ? "" : "none";
  }
  function fmtSpan(h) {
    const [lo, hi] = h.workspace;
    return "[" + fmt(1e3 * lo[0], 0) + ", " + fmt(1e3 * hi[0], 0) + "] mm";
  }

  // -- frames -----------------------------------------------------------------------------
  function onFrame(f) {
    if (f.reset) clearCharts();
    const t = f.t, s = f.series || {}, n = t.length;
    const col = (name, scale) => {
      const a = s[name];
      if (!a) return new Array(n).fill(null);
      return a.map((v) => (v === null || v === undefined) ? null : v * scale);
    };
    if (n && st.hello) {
      const h = st.hello, r = -(h.K1[0] / h.K2[0]);
      pushChart("c-pos", t, [col("x1", 1e3), col("x2", 1e3), col("y1", 1e3), col("ybar1", 1e3),
                             col("y2", 1e3), col("ybar2", 1e3), col("xh", 1e3)]);
      pushChart("c-force", t, [col("f1", 1), col("f2", 1), col("f2", r)]);
      pushChart("c-energy", t, [col("E1", 1e3), col("E2", 1e3), new Array(n).fill(1e3 * h.Ebar1),
                                new Array(n).fill(1e3 * h.Ebar2), col("inflight", 1e3), col("margin", 1e3)]);
      for (const k in s) {
        for (let i = n - 1; i >= 0; i--) if (s[k][i] !== null && s[k][i] !== undefined) { st.last[k] = s[k][i]; break; }
      }
      st.tLast = t[n - 1];
      redraw();
    }
    st.frames++;
    if (f.panels) { st.panels = f.panels; panels(f.panels); }
    if (f.server) server(f.server);
    drawPad();
  }

  function row(cells, head) {
    return "<tr>" + cells.map((c, i) => (i === 0 || head) ? "<th>" + c + "</th>" : "<td>" + c + "</td>").join("") + "</tr>";
  }
  function panels(p) {
    const sides = p.sides || {};
    const states = Object.values(sides).map((q) => q.state);
    const rs = $("runstate");
    if (st.finished) { rs.textContent = "finished"; rs.className = "pill"; }
    else if (states.includes("running")) { rs.textContent = "running"; rs.className = "pill on"; }
    else if (states.length && states.every((q) => q === "waiting")) { rs.textContent = "waiting for Start"; rs.className = "pill wait"; }
    else if (states.length && states.every((q) => q === "done")) { rs.textContent = "stopped"; rs.className = "pill off"; }
    else { rs.textContent = "starting…"; rs.className = "pill wait"; }
    const en = Object.values(sides).filter((q) => q.enabled !== undefined && q.enabled !== null).map((q) => q.enabled);
    if (en.length && performance.now() - st.userToggle > 800) $("pspm").checked = en.every((e) => e);
    let e = row(["", "master (1)", "slave (2)"], true);
    const g = (r, k, sc, d) => sides[r] && sides[r][k] !== undefined ? fmt(sides[r][k] * (sc || 1), d === undefined ? 2 : d) : "–";
    e += row(["state", sides.master ? sides.master.state : "–", sides.slave ? sides.slave.state : "–"]);
    e += row(["PSPM", sides.master ? (sides.master.enabled ? "on" : "off") : "–", sides.slave ? (sides.slave.enabled ? "on" : "off") : "–"]);
    e += row(["E / Ē [mJ]", g("master", "E", 1e3) + " / " + g("master", "Ebar", 1e3, 0), g("slave", "E", 1e3) + " / " + g("slave", "Ebar", 1e3, 0)]);
    e += row(["sent / received [mJ]", g("master", "energy_sent", 1e3) + " / " + g("master", "energy_credited", 1e3),
              g("slave", "energy_sent", 1e3) + " / " + g("slave", "energy_credited", 1e3)]);
    e += row(["in flight [mJ]", fmt(p.inflight === null ? null : 1e3 * p.inflight), ""]);
    e += row(["passivity margin [mJ]", "now " + fmt(p.margin === null ? null : 1e3 * p.margin),
              "min so far " + fmt(p.margin_min === null ? null : 1e3 * p.margin_min)]);
    $("energy").innerHTML = e;
    let nt = row(["", "sent", "arrived", "accepted", "stale", "duplicates", "lost", "rejected"], true);
    for (const d of ["1->2", "2->1"]) {
      const q = (p.network || {})[d];
      if (!q) continue;
      const rej = Object.entries(q.rejected || {}).map(([k, v]) => k + " " + v).join(", ") || "0";
      nt += row([d.replace("->", "→"), q.sent === null ? "–" : q.sent, q.arrived,
                 q.accepted + " (" + fmt(q.accepted_pct, 1) + " %)", q.stale, q.duplicates,
                 q.lost === null ? "–" : q.lost, rej]);
    }
    $("network").innerHTML = nt;
    let sv = row(["", "period p50 [ms]", "p99 [ms]", "max [ms]", "deadline misses", "snapshots (dropped)"], true);
    for (const r of ["master", "slave"]) {
      const q = sides[r];
      if (!q || q.state === "absent") continue;
      const lk = q.link || {};
      sv += row([r, g(r, "period_p50", 1e3, 3), g(r, "period_p99", 1e3, 3), g(r, "period_max", 1e3, 1),
                 q.misses === undefined ? "–" : q.misses, (q.snapshots || 0) + " (" + (lk.dropped || 0) + ")"]);
    }
    $("servo").innerHTML = sv + (st.serverRow || "");
    hist(p.network || {});
  }
  function server(sv) {
    const ref = Object.entries(sv.refused).filter(([, v]) => v).map(([k, v]) => k + " " + v).join(", ") || "none";
    st.server = sv;
    st.serverRow = row(["page commands", "accepted " + sv.accepted, "refused: " + ref, "", "", "frames dropped " + sv.dropped_frames]);
  }
  function hist(net) {
    const cv = $("hist"), cx = cv.getContext("2d");
    cx.clearRect(0, 0, cv.width, cv.height);
    const hs = [["1->2", "#1565c0"], ["2->1", "#c62828"]].filter(([d]) => net[d]);
    if (!hs.length) return;
    let top = 1, last = 10;
    for (const [d] of hs) net[d].delay_hist.forEach((v, i) => { if (v) { top = Math.max(top, v); last = Math.max(last, i + 2); } });
    const bw = (cv.width - 40) / last, H = cv.height - 18, bin = net[hs[0][0]].delay_bin;
    hs.forEach(([d, color], j) => {
      cx.fillStyle = color; cx.globalAlpha = 0.55;
      net[d].delay_hist.slice(0, last).forEach((v, i) => {
        const h = H * v / top;
        cx.fillRect(30 + i * bw + j * bw / 2, H - h, Math.max(1, bw / 2), h);
      });
    });
    cx.globalAlpha = 1; cx.fillStyle = "#555"; cx.font = "11px sans-serif";
    for (let i = 0; i <= last; i += Math.max(1, Math.round(last / 8))) cx.fillText(fmt(1e3 * i * bin, 0), 30 + i * bw, cv.height - 4);
    cx.fillText("ms", cv.width - 18, cv.height - 4);
  }

  // -- the operator's pad -------------------------------------------------------------------
  function padMap(h) {
    const pad = $("pad"), [lo, hi] = h.workspace, two = h.pointer_axes > 1;
    const X = (x) => 10 + (x - lo[0]) / (hi[0] - lo[0]) * (pad.width - 20);
    const Y = two ? (y) => pad.height - 10 - (y - lo[1]) / (hi[1] - lo[1]) * (pad.height - 20) : null;
    return {pad, X, Y, two};
  }
  function drawPad() {
    const h = st.hello;
    if (!h) return;
    const {pad, X, Y, two} = padMap(h), cx = pad.getContext("2d"), L = st.last;
    cx.clearRect(0, 0, pad.width, pad.height);
    cx.strokeStyle = "#6d4c41"; cx.setLineDash([4, 4]);
    for (const s of ["master", "slave"]) {
      const w = h.wall[s];
      if (w.enabled && w.axis === 0) { cx.beginPath(); cx.moveTo(X(w.position), 0); cx.lineTo(X(w.position), pad.height); cx.stroke(); }
    }
    cx.setLineDash([]);
    const dot = (x, y, color, fill, r) => {
      if (x === undefined || x === null) return;
      cx.beginPath(); cx.arc(X(x), y, r || 8, 0, 2 * Math.PI);
      cx.strokeStyle = color; cx.lineWidth = 2; cx.stroke();
      if (fill) { cx.fillStyle = color; cx.fill(); }
    };
    const yy = (v, row) => two ? (v === undefined || v === null ? pad.height / 2 : Y(v)) : row;
    if (L.grasp > 0.5) { cx.globalAlpha = 0.35; dot(L.xh, yy(L.xh_1, pad.height * 0.38), "#2e7d32", true, 12); cx.globalAlpha = 1; }
    dot(L.xh, yy(L.xh_1, pad.height * 0.38), "#2e7d32", false, 12);
    dot(L.x2, yy(L.x2_1, pad.height * 0.68), "#c62828", true, 7);
    dot(L.x1, yy(L.x1_1, pad.height * 0.38), "#1565c0", true, 7);
  }
  function sendHand(e, force) {
    const h = st.hello;
    if (!h || !h.mouse) return;
    const now = performance.now();
    if (!force && now - st.lastSend < 16) return;     // ~60 a second
    st.lastSend = now;
    const pad = $("pad"), r = pad.getBoundingClientRect();
    const cl = (v) => Math.min(1, Math.max(0, v));
    // the pad's inner area (10 px border) spans the workspace
    const u = [cl((e.clientX - r.left - 10 * r.width / pad.width) / (r.width * (pad.width - 20) / pad.width))];
    if (h.pointer_axes > 1) u.push(cl(1 - (e.clientY - r.top - 10 * r.height / pad.height) / (r.height * (pad.height - 20) / pad.height)));
    send({cmd: "hand", u, grasp: st.down});
    st.sentHand++;
  }
  const pad = $("pad");
  pad.addEventListener("pointerdown", (e) => { st.down = true; pad.setPointerCapture(e.pointerId); sendHand(e, true); e.preventDefault(); });
  pad.addEventListener("pointermove", (e) => sendHand(e, false));
  const up = (e) => { if (st.down) { st.down = false; sendHand(e, true); } };
  pad.addEventListener("pointerup", up);
  pad.addEventListener("pointercancel", up);

  // -- controls ---------------------------------------------------------------------------
  function send(o) { if (st.ws && st.ws.readyState === 1) st.ws.send(JSON.stringify(o)); }
  $("start").onclick = () => send({cmd: "start"});
  $("stop").onclick = () => send({cmd: "stop"});
  $("pspm").onchange = (e) => { st.userToggle = performance.now(); send({cmd: "pspm", enabled: e.target.checked}); };
  $("relay").onsubmit = (e) => {
    e.preventDefault();
    const num = (id, sc) => { const v = $(id).value.trim(), x = Number(v); return v !== "" && isFinite(x) ? x * sc : v; };
    send({cmd: "relay", delay_min: num("dmin", 1e-3), delay_max: num("dmax", 1e-3), loss: num("loss", 1), duplicate: num("dup", 1)});
  };

  function message(m) {
    if (m.type === "hello") setup(m);
    else if (m.type === "frame") onFrame(m);
    else if (m.type === "error") {
      st.errors.push(m.message);
      (m.reason === "relay" ? $("relaymsg") : $("msg")).textContent = m.message;
    } else if (m.type === "relay") {
      const el = $("relaymsg");
      if (m.ok) {
        const c = m.channel;
        el.style.color = "#2e7d32";
        el.textContent = "set: delay " + fmt(1e3 * c.delay.min, 0) + "–" + fmt(1e3 * c.delay.max, 0) + " ms, loss " + c.loss + ", duplicate " + c.duplicate;
      } else { el.style.color = "#c62828"; el.textContent = m.error; }
    } else if (m.type === "finished") {
      st.finished = m;
      $("runstate").textContent = "finished"; $("runstate").className = "pill";
      $("msg").textContent = m.message || "";
    }
  }

  // -- the connection (reconnects) --------------------------------------------------------
  function connect() {
    const c = $("conn");
    const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws" + QS);
    st.ws = ws;
    ws.onopen = () => { st.connected = true; st.connects = (st.connects || 0) + 1; st.retry = 1000;
                        c.textContent = "connected"; c.className = "pill on"; };
    ws.onmessage = (ev) => { try { message(JSON.parse(ev.data)); } catch (err) { st.errors.push(String(err)); } };
    ws.onclose = () => {
      st.connected = false;
      c.textContent = "disconnected · reconnecting in " + (st.retry / 1000).toFixed(0) + " s"; c.className = "pill off";
      setTimeout(connect, st.retry);
      st.retry = Math.min(5000, st.retry * 1.5);
    };
  }
  connect();
})();
