// mtlplan view: one page for a live run (websocket) and for a replay of a record.
// The server sends a "snapshot" then "delta"s (deploy/view/model.py documents the shape);
// the page keeps the whole timeline, so a live run can be scrubbed back like a replay.
'use strict';
(() => {
  const NS = 'http://www.w3.org/2000/svg';
  const $ = (id) => document.getElementById(id);
  const svg = $('arena');

  // ------------------------------------------------------------------ the run as the page knows it
  const M = {
    meta: null, track: {}, maxStep: -1, dense: {}, regions: [], plans: {}, agents: {},
    hub: [], latency: {}, events: [], ended: false, gone: {},
  };
  const V = {
    t: 0, follow: true, playing: false, lastTick: 0, tool: 'move', nextId: 1, pending: {},
    shownRevision: null, shown: {}, anim: null, drag: null, rubber: null, draft: [], dirty: true,
    renderedAt: {}, receivedAt: {}, lastRendered: -1, lastReceived: -1, colors: {}, avoid: new Set(), connected: false,
  };
  window.mtlView = { M, V, renderedAt: V.renderedAt, receivedAt: V.receivedAt, ready: false, answers: [] };

  // ------------------------------------------------------------------ websocket
  const wsUrl = (location.protocol === 'https:' ? 'wss://' : 'ws://') + location.host + location.pathname.replace(/[^/]*$/, '') + 'ws';
  let socket = null;
  function openSocket() {
    socket = new WebSocket(wsUrl);
    socket.onopen = () => { V.connected = true; status(); };
    socket.onclose = () => { V.connected = false; status(); };
    socket.onmessage = (ev) => {
      const msg = JSON.parse(ev.data);
      if (msg.type === 'snapshot') { reset(); merge(msg); setup(); }
      else if (msg.type === 'delta') merge(msg);
      else if (msg.type === 'answer') answered(msg);
      V.dirty = true;
    };
  }
  function send(request) {
    if (!socket || socket.readyState !== WebSocket.OPEN) { showAnswer('refused', 'not connected to the run'); return; }
    request.op = 'inject';
    request.id = V.nextId++;
    V.pending[request.id] = request;
    socket.send(JSON.stringify(request));
    showAnswer('pending', `sent: ${describe(request)} …`);
  }
  function describe(r) { return `${r.kind} ${r.region}`; }
  function answered(msg) {
    const request = V.pending[msg.id] || { kind: '?', region: '?' };
    delete V.pending[msg.id];
    const what = describe(request);
    window.mtlView.answers.push({ ...msg, kind: request.kind, region: request.region });
    if (msg.applied) showAnswer('applied', `applied: ${what} (regions revision ${msg.revision})`);
    else showAnswer('refused', `refused: ${what}: ${msg.reason}`);
    if (V.drag && V.drag.released) {  // keep the dragged region where it was dropped until the env's regions arrive
      if (msg.applied) V.drag.until = msg.revision; else V.drag = null;
    }
    V.dirty = true;
  }
  function showAnswer(kind, text) { const el = $('answer'); el.className = 'answer ' + kind; el.textContent = text; }

  // ------------------------------------------------------------------ merging what arrives
  function reset() {
    Object.assign(M, { meta: null, track: {}, maxStep: -1, dense: {}, regions: [], plans: {}, agents: {}, hub: [], latency: {}, events: [], ended: false, gone: {} });
    V.shownRevision = null; V.shown = {}; V.regionsDrawn = null;
    $('events').textContent = '';
  }
  function merge(msg) {
    if (msg.meta) M.meta = msg.meta;
    if ('ended' in msg) M.ended = msg.ended;
    for (const [k, a, x, y, th, path] of msg.frames || []) {
      (M.track[a] ||= [])[k] = path && path.length ? [x, y, th, path] : [x, y, th];
      if (k > M.maxStep) M.maxStep = k;
    }
    if (msg.frames && msg.frames.length && M.meta) {  // receivedAt[k]: when every live robot's state of k was in
      const stamp = Date.now(), agents = M.meta.agents.filter((a) => !M.gone[a]);
      for (let k = V.lastReceived + 1; k <= M.maxStep && agents.every((a) => M.track[a] && M.track[a][k]); k++) {
        V.receivedAt[k] = stamp; V.lastReceived = k;
      }
    }
    if (msg.dense) Object.assign(M.dense, msg.dense);
    if (msg.regions && msg.regions.length) {
      M.regions.push(...msg.regions);
      M.regions.sort((p, q) => p.step - q.step || p.revision - q.revision);
    }
    Object.assign(M.plans, msg.plans || {});
    Object.assign(M.agents, msg.agents || {});
    for (const h of msg.hub || []) M.hub.push(h);
    for (const [k, a, ms] of msg.latency || []) M.latency[k] = Math.max(M.latency[k] || 0, ms);
    for (const e of msg.events || []) {
      M.events.push(e); logEvent(e);
      if (e.role === 'agent' && (e.kind === 'lost' || e.kind === 'joined')) M.gone[e.id] = e.kind === 'lost' && !M.ended;
    }
    status();
  }

  // ------------------------------------------------------------------ set-up of the arena
  let layers = {};
  function setup() {
    const m = M.meta; if (!m) return;
    const [x0, x1, y0, y1] = m.workspace, pad = 0.05 * Math.max(x1 - x0, y1 - y0);
    svg.setAttribute('viewBox', `${x0 - pad} ${-y1 - pad} ${x1 - x0 + 2 * pad} ${y1 - y0 + 2 * pad}`);
    svg.textContent = '';
    agentEls = {};
    const ws = el('rect', { class: 'workspace', x: x0, y: -y1, width: x1 - x0, height: y1 - y0, 'vector-effect': 'non-scaling-stroke' });
    svg.appendChild(ws);
    for (const name of ['regions', 'labels', 'tasks', 'plans', 'trails', 'robots', 'overlay']) layers[name] = svg.appendChild(el('g', { id: 'layer-' + name }));
    m.agents.forEach((a, i) => { V.colors[a] = `hsl(${(i * 137.508) % 360}, 65%, 45%)`; });
    V.avoid = new Set();
    for (const spec of [...Object.values(m.specs || {}), m.group_spec || '']) {
      for (const hit of String(spec || '').matchAll(/!\s*\(?\s*([A-Za-z_][A-Za-z0-9_]*)/g)) V.avoid.add(hit[1]);
    }
    $('run-name').textContent = `${m.name || ''} · run ${m.run || '?'} · ${m.agents.length} agents · dt ${m.dt} s`;
    $('mode').textContent = m.mode;
    $('tools').style.display = m.mode === 'live' ? '' : 'none';
    $('follow-label').style.display = m.mode === 'live' ? '' : 'none';
    V.follow = m.mode === 'live';
    $('follow').checked = V.follow;
    V.t = V.follow ? Math.max(0, M.maxStep) : 0;
    buildAgentTable();
    window.mtlView.ready = true;
    V.dirty = true;
  }
  function el(tag, attrs = {}, text) {
    const node = document.createElementNS(NS, tag);
    for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
    if (text !== undefined) node.textContent = text;
    return node;
  }

  // ------------------------------------------------------------------ poses at a (fractional) step
  function poseAt(agent, t) {
    const dense = M.dense[agent];
    const track = M.track[agent] || [];
    const k = Math.floor(t), f = t - k;
    const at = (j) => { for (let i = Math.min(j, track.length - 1); i >= 0; i--) if (track[i]) return track[i]; return null; };
    const here = at(k);
    if (!here) return null;
    if (dense && dense.points.length) {
      const idx = Math.min(t * dense.per_step, dense.points.length - 1), i = Math.floor(idx), g = idx - i;
      const p = dense.points[i], q = dense.points[Math.min(i + 1, dense.points.length - 1)];
      const th = (Math.hypot(q[0] - p[0], q[1] - p[1]) > 1e-6) ? Math.atan2(q[1] - p[1], q[0] - p[0]) : here[2];
      return [p[0] + g * (q[0] - p[0]), p[1] + g * (q[1] - p[1]), th];
    }
    const next = track[k + 1];
    if (!next || f === 0) return here;
    if (next[3] && track[k]) {  // the env's sub-step path from step k to k+1
      const path = [here, ...next[3]], idx = f * (path.length - 1), i = Math.floor(idx), g = idx - i;
      const p = path[i], q = path[Math.min(i + 1, path.length - 1)];
      const th = Math.hypot(q[0] - p[0], q[1] - p[1]) > 1e-6 ? Math.atan2(q[1] - p[1], q[0] - p[0]) : here[2];
      return [p[0] + g * (q[0] - p[0]), p[1] + g * (q[1] - p[1]), th];
    }
    let dth = next[2] - here[2]; dth = Math.atan2(Math.sin(dth), Math.cos(dth));
    return [here[0] + f * (next[0] - here[0]), here[1] + f * (next[1] - here[1]), here[2] + f * dth];
  }
  function trailUpTo(agent, t) {
    const track = M.track[agent] || [], pts = [];
    const dense = M.dense[agent];
    if (dense && dense.points.length) {
      const n = Math.min(Math.floor(t * dense.per_step), dense.points.length - 1);
      for (let i = 0; i <= n; i++) pts.push(dense.points[i]);
    } else {
      for (let k = 0; k <= Math.min(Math.floor(t), track.length - 1); k++) {
        if (!track[k]) continue;
        if (track[k][3]) pts.push(...track[k][3]);
        pts.push(track[k]);
      }
    }
    const now = poseAt(agent, t); if (now) pts.push(now);
    return pts.map((p) => `${p[0]},${-p[1]}`).join(' ');
  }
  function regionsAt(t) {
    let found = M.regions[0];
    for (const entry of M.regions) if (entry.step <= Math.floor(t) + 1e-9 || (V.follow && M.meta.mode === 'live')) found = entry;
    return found;
  }
  function hubAt(t) { let found = null; for (const h of M.hub) if (h.step <= t + 1e-9 || V.follow) found = h; return found; }
  function centroid(vs) { let x = 0, y = 0; for (const v of vs) { x += v[0]; y += v[1]; } return [x / vs.length, y / vs.length]; }

  // ------------------------------------------------------------------ drawing
  function regionColor(name) {
    if (V.avoid.has(name)) return '#d64545';
    if (/^goal/.test(name)) return '#2f9e5b';
    return '#3b6fd1';
  }
  function drawRegions(now) {
    const entry = regionsAt(V.t);
    if (!entry) return false;
    const d = V.drag;  // a dropped region waits for the env: its answer's revision, or the region changed
    if (d && d.released && ((d.until !== undefined && entry.revision >= d.until)
        || JSON.stringify(entry.regions[d.name]) !== d.orig)) V.drag = null;
    if (entry.revision !== V.shownRevision) {  // animate from what is on screen to the new set
      const from = {};
      for (const [name, vs] of Object.entries(V.shown)) from[name] = vs;
      V.anim = { from, to: entry.regions, start: now, ms: 450 };
      V.shownRevision = entry.revision;
    }
    const a = V.anim;
    if (!a && !V.drag && !V.dragWas && V.regionsDrawn === entry.revision) return false;
    V.regionsDrawn = entry.revision; V.dragWas = !!V.drag;
    const f = a ? Math.min(1, (now - a.start) / a.ms) : 1, ease = f * (2 - f);
    const names = new Set([...Object.keys(entry.regions), ...Object.keys(a ? a.from : {})]);
    const shown = {};
    layers.regions.textContent = ''; layers.labels.textContent = '';
    for (const name of [...names].sort()) {
      let vs = entry.regions[name], opacity = 1;
      const old = a && a.from[name];
      if (!vs) { if (f >= 1) continue; vs = old; opacity = 1 - ease; }
      else if (old && old.length === vs.length && f < 1) vs = vs.map((v, i) => [old[i][0] + ease * (v[0] - old[i][0]), old[i][1] + ease * (v[1] - old[i][1])]);
      else if (!old && a && f < 1) opacity = ease;
      if (V.drag && V.drag.name === name) vs = vs.map((v) => [v[0] + V.drag.dx, v[1] + V.drag.dy]);
      shown[name] = vs;
      const color = regionColor(name);
      layers.regions.appendChild(el('polygon', {
        class: 'region' + (V.drag && V.drag.name === name ? ' dragging' : ''), 'data-region': name,
        points: vs.map((v) => `${v[0]},${-v[1]}`).join(' '), fill: color, stroke: color, opacity,
        'vector-effect': 'non-scaling-stroke',
      }));
      const [cx, cy] = centroid(vs);
      layers.labels.appendChild(el('text', { class: 'region-label', x: cx, y: -cy, opacity }, name));
    }
    V.shown = shown;
    if (a && f >= 1) V.anim = null;
    return !!V.anim;
  }
  let agentEls = {};
  function agentEl(a) {  // one set of elements per robot, reused frame after frame
    if (!agentEls[a]) {
      const color = V.colors[a], ns = { 'vector-effect': 'non-scaling-stroke' };
      const e = {
        trail: layers.trails.appendChild(el('polyline', { class: 'trail', stroke: color, ...ns })),
        plan: layers.plans.appendChild(el('polyline', { class: 'plan', stroke: color, ...ns })),
        g: layers.robots.appendChild(el('g', { class: 'robot-g', 'data-agent': a })),
      };
      e.circle = e.g.appendChild(el('circle', { class: 'robot', fill: color, ...ns }));
      e.heading = e.g.appendChild(el('line', { class: 'heading', ...ns }));
      e.label = e.g.appendChild(el('text', { class: 'robot-label' }));
      agentEls[a] = e;
    }
    return agentEls[a];
  }
  function set(node, attrs) { for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v); }
  function drawAgents() {
    const m = M.meta, t = V.t, r = Math.max(m.radius || 0.1, 0.12);
    const hub = hubAt(t), task = {};
    if (hub) for (const [region, agent] of Object.entries(hub.assignment || {})) (task[agent] ||= []).push(region);
    layers.tasks.textContent = '';
    for (const a of m.agents) {
      const e = agentEl(a), pose = poseAt(a, t);
      e.trail.setAttribute('points', trailUpTo(a, t));
      const plan = M.plans[a];
      if (plan && (m.mode === 'live' ? V.follow : true)) {
        const from = m.mode === 'live' ? Math.max(plan.from_step, Math.floor(t)) : Math.floor(t);
        e.plan.setAttribute('points', plan.outputs.slice(from - plan.from_step).map((p) => `${p[0]},${-p[1]}`).join(' '));
      } else e.plan.setAttribute('points', '');
      if (!pose) { e.g.setAttribute('display', 'none'); continue; }
      e.g.removeAttribute('display');
      const [x, y, th] = pose;
      for (const region of task[a] || []) {
        const vs = V.shown[region];
        if (vs) { const [cx, cy] = centroid(vs); layers.tasks.appendChild(el('line', { class: 'task-line', x1: x, y1: -y, x2: cx, y2: -cy, 'vector-effect': 'non-scaling-stroke' })); }
      }
      set(e.circle, { cx: x, cy: -y, r });
      set(e.heading, { x1: x, y1: -y, x2: x + 1.8 * r * Math.cos(th), y2: -y - 1.8 * r * Math.sin(th) });
      set(e.label, { x: x + 1.3 * r, y: -y - 1.3 * r });
      const text = a + (task[a] ? ' → ' + task[a].join(',') : '');
      if (e.label.textContent !== text) e.label.textContent = text;
    }
    drawOverlay();
  }
  function drawOverlay() {
    layers.overlay.textContent = '';
    if (V.rubber) {
      const [p, q] = V.rubber;
      layers.overlay.appendChild(el('rect', { class: 'rubber', x: Math.min(p[0], q[0]), y: -Math.max(p[1], q[1]), width: Math.abs(q[0] - p[0]), height: Math.abs(q[1] - p[1]), 'vector-effect': 'non-scaling-stroke' }));
    }
    if (V.draft.length) {
      layers.overlay.appendChild(el('polyline', { class: 'draft', points: V.draft.map((p) => `${p[0]},${-p[1]}`).join(' '), 'vector-effect': 'non-scaling-stroke' }));
    }
  }
  function buildAgentTable() {
    const body = $('agents').tBodies[0]; body.textContent = '';
    for (const a of M.meta.agents) {
      const row = body.insertRow(); row.dataset.agent = a;
      row.innerHTML = `<td><span class="dot" style="background:${V.colors[a]}"></span></td><td>${escapeHtml(a)}</td><td></td><td class="num"></td><td class="num"></td><td></td>`;
    }
  }
  function fmt(v, digits = 3) { return v === null || v === undefined ? '–' : Number(v).toFixed(digits); }
  function drawTable() {
    const hub = hubAt(V.t), task = {};
    if (hub) for (const [region, agent] of Object.entries(hub.assignment || {})) (task[agent] ||= []).push(region);
    for (const row of $('agents').tBodies[0].rows) {
      const a = row.dataset.agent, info = M.agents[a] || {};
      row.cells[2].textContent = M.gone[a] ? 'lost' : (info.status || '–') + (info.late ? ' (late)' : '');
      row.cells[3].textContent = fmt(info.robustness);
      row.cells[4].textContent = info.replan_ms === null || info.replan_ms === undefined ? '–' : `${info.replan_ms.toFixed(0)} ms`;
      row.cells[5].textContent = (task[a] || []).join(', ');
      row.className = M.gone[a] || (info.status && info.status !== 'feasible') ? 'bad' : '';
    }
    const chart = $('latency'); chart.textContent = '';
    const H = Math.max(1, (M.meta && M.meta.horizon) || M.maxStep), steps = Object.keys(M.latency).map(Number);
    const top = Math.max(1, ...steps.map((k) => M.latency[k]));
    const pts = steps.sort((p, q) => p - q).map((k) => `${(300 * k / H).toFixed(1)},${(58 - 54 * M.latency[k] / top).toFixed(1)}`).join(' ');
    chart.appendChild(el('polyline', { points: pts, fill: 'none', stroke: '#3b6fd1', 'stroke-width': 1.5 }));
    chart.appendChild(el('line', { x1: 300 * V.t / H, x2: 300 * V.t / H, y1: 0, y2: 60, stroke: '#d64545' }));
    chart.appendChild(el('text', { x: 3, y: 11, 'font-size': 10, fill: '#687385' }, `max ${top.toFixed(0)} ms`));
  }
  function status() {
    const c = $('connection');
    const live = M.meta && M.meta.mode === 'live';
    c.textContent = !live ? 'record' : M.ended ? 'run finished' : V.connected ? 'connected' : 'disconnected';
    c.className = 'badge ' + (!live || M.ended || V.connected ? 'ok' : 'bad');
    if (live && !V.connected) $('tools').style.display = 'none';
  }
  function drawClock() {
    const m = M.meta, k = V.follow && m.mode === 'live' ? Math.max(0, M.maxStep) : Math.floor(V.t + 1e-9);
    const H = m.horizon || 0;
    $('clock').textContent = `step ${k} / ${H} · t = ${(k * m.dt).toFixed(1)} s`;
    $('step-label').textContent = `step ${V.t.toFixed(1)}`;
    const slider = $('slider');
    slider.max = String(m.mode === 'live' ? Math.max(0, M.maxStep) : H);
    if (document.activeElement !== slider) slider.value = String(V.t);
    const hub = hubAt(V.t);
    $('group').textContent = hub && hub.robustness !== undefined && m.group_spec ? `group ${fmt(hub.robustness)} (${(hub.note || '').split(':')[0]})` : '';
  }
  function escapeHtml(s) { return String(s).replace(/[&<>"']/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' }[c])); }
  function logEvent(e) {
    const li = document.createElement('li');
    const { step, kind, ...rest } = e;
    let detail = '';
    if (kind === 'inject') { detail = `${rest.action} ${rest.region}: ${rest.applied ? 'applied' : 'refused: ' + rest.reason}`; li.className = rest.applied ? 'inject-applied' : 'inject-refused'; }
    else if (kind === 'regions_changed') detail = rest.cause || '';
    else if (kind === 'touching') detail = `agent ${rest.agent} in ${(rest.regions || []).join(', ')}`;
    else if (kind === 'reassigned') detail = JSON.stringify(rest.assignment || {});
    else detail = Object.entries(rest).filter(([k]) => !['feasible_again_step', 'steps_to_feasible', 'regions'].includes(k)).map(([k, v]) => `${k}=${typeof v === 'object' ? JSON.stringify(v) : v}`).join(' ');
    li.textContent = `[${step}] ${kind} ${detail}`;
    const list = $('events'); list.insertBefore(li, list.firstChild);
    while (list.children.length > 400) list.removeChild(list.lastChild);
  }

  // ------------------------------------------------------------------ the animation loop
  function tick(now) {
    requestAnimationFrame(tick);
    if (!M.meta) return;
    const m = M.meta, elapsed = V.lastTick ? (now - V.lastTick) / 1000 : 0;
    V.lastTick = now;
    const top = m.mode === 'live' ? Math.max(0, M.maxStep) : m.horizon;
    if (V.follow && m.mode === 'live') {
      const target = top;
      if (V.t !== target) { V.t = (target - V.t > 2 || target < V.t) ? target : V.t + Math.min(target - V.t, Math.max(elapsed / m.dt, (target - V.t) * Math.min(1, elapsed * 8))); V.dirty = true; }
    } else if (V.playing) {
      V.t = Math.min(top, V.t + elapsed / m.dt);
      if (V.t >= top) { V.playing = false; $('play').textContent = '▶'; }
      V.dirty = true;
    }
    if (!V.dirty && !V.anim && !V.drag) return;
    V.dirty = false;
    const animating = drawRegions(now);
    drawAgents(); drawTable(); drawClock();
    if (animating) V.dirty = true;
    // renderedAt[k]: when a frame holding every (live) robot's state of step k was first painted
    const stamp = Date.now();
    for (let k = V.lastRendered + 1; k <= V.lastReceived; k++) V.renderedAt[k] = stamp;
    V.lastRendered = V.lastReceived;
  }

  // ------------------------------------------------------------------ editing with the mouse
  function world(ev) {
    const p = svg.createSVGPoint(); p.x = ev.clientX; p.y = ev.clientY;
    const q = p.matrixTransform(svg.getScreenCTM().inverse());
    return [q.x, -q.y];
  }
  function newName() {
    const typed = $('new-name').value.trim();
    if (typed) return typed;
    const taken = new Set(Object.keys(V.shown));
    let i = 1; while (taken.has('obstacle' + i)) i++;
    return 'obstacle' + i;
  }
  const round = (v) => Math.round(v * 1000) / 1000;
  svg.addEventListener('pointerdown', (ev) => {
    if (!M.meta || M.meta.mode !== 'live' || !V.connected) return;
    const p = world(ev), target = ev.target.closest && ev.target.closest('[data-region]');
    const region = target ? target.dataset.region : null;
    if (V.tool === 'move' && region) {
      const orig = JSON.stringify((regionsAt(V.t) || { regions: {} }).regions[region]);
      V.drag = { name: region, start: p, dx: 0, dy: 0, orig };
      svg.setPointerCapture(ev.pointerId);
    }
    else if (V.tool === 'delete' && region) send({ kind: 'remove', region });
    else if (V.tool === 'box') { V.rubber = [p, p]; svg.setPointerCapture(ev.pointerId); }
    else if (V.tool === 'polygon') {
      const first = V.draft[0], scale = (M.meta.workspace[1] - M.meta.workspace[0]) / 60;
      if (first && V.draft.length >= 3 && Math.hypot(p[0] - first[0], p[1] - first[1]) < scale) finishPolygon();
      else V.draft.push(p);
    }
    V.dirty = true;
  });
  svg.addEventListener('pointermove', (ev) => {
    if (V.drag && !V.drag.released) { const p = world(ev); V.drag.dx = p[0] - V.drag.start[0]; V.drag.dy = p[1] - V.drag.start[1]; V.dirty = true; }
    else if (V.rubber) { V.rubber[1] = world(ev); V.dirty = true; }
  });
  svg.addEventListener('pointerup', (ev) => {
    if (V.drag && !V.drag.released) {
      const d = V.drag;
      if (Math.hypot(d.dx, d.dy) > 1e-3) { d.released = true; send({ kind: 'move', region: d.name, by: [round(d.dx), round(d.dy)] }); }
      else V.drag = null;
    } else if (V.rubber) {
      const [p, q] = V.rubber; V.rubber = null;
      if (Math.abs(q[0] - p[0]) > 1e-3 && Math.abs(q[1] - p[1]) > 1e-3) {
        send({ kind: 'add', region: newName(), box: [round(Math.min(p[0], q[0])), round(Math.max(p[0], q[0])), round(Math.min(p[1], q[1])), round(Math.max(p[1], q[1]))] });
      }
    }
    V.dirty = true;
  });
  svg.addEventListener('dblclick', () => { if (V.tool === 'polygon' && V.draft.length >= 3) finishPolygon(); });
  function finishPolygon() {
    const pts = V.draft.map((p) => [round(p[0]), round(p[1])]); V.draft = [];
    send({ kind: 'add', region: newName(), polygon: pts });
    V.dirty = true;
  }
  document.addEventListener('keydown', (ev) => {
    if (ev.key === 'Escape') { V.draft = []; V.rubber = null; V.drag = null; V.dirty = true; }
    if (ev.key === 'Enter' && V.tool === 'polygon' && V.draft.length >= 3) finishPolygon();
  });
  const hints = {
    move: 'Drag a region to move it; the environment applies it at the next step.',
    box: 'Drag on the arena to draw a box; it becomes a new region with the name above.',
    polygon: 'Click the corners of a convex polygon; click the first corner again (or press Enter) to finish; Esc cancels.',
    delete: 'Click a region to remove it.',
  };
  for (const radio of document.querySelectorAll('input[name=tool]')) {
    radio.addEventListener('change', () => { V.tool = radio.value; V.draft = []; $('tool-hint').textContent = hints[V.tool]; V.dirty = true; });
  }
  $('tool-hint').textContent = hints.move;

  // ------------------------------------------------------------------ timeline
  $('slider').addEventListener('input', () => {
    V.t = Number($('slider').value);
    if (V.follow && V.t < M.maxStep) { V.follow = false; $('follow').checked = false; }
    V.dirty = true;
  });
  $('follow').addEventListener('change', () => { V.follow = $('follow').checked; V.playing = false; V.dirty = true; });
  $('play').addEventListener('click', () => {
    V.playing = !V.playing;
    if (V.playing) { V.follow = false; $('follow').checked = false; if (V.t >= (M.meta.mode === 'live' ? M.maxStep : M.meta.horizon)) V.t = 0; }
    $('play').textContent = V.playing ? '❚❚' : '▶';
    V.dirty = true;
  });

  // ------------------------------------------------------------------ for tests and tools
  Object.assign(window.mtlView, {
    seek(t) { V.follow = false; V.playing = false; V.t = t; V.dirty = true; },
    setTool(tool) { const radio = document.querySelector(`input[name=tool][value=${tool}]`); radio.checked = true; radio.dispatchEvent(new Event('change')); },
    screenOf(x, y) {
      const p = svg.createSVGPoint(); p.x = x; p.y = -y;
      const q = p.matrixTransform(svg.getScreenCTM()); return [q.x, q.y];
    },
    regionCentre(name) { const vs = V.shown[name]; return vs ? centroid(vs) : null; },
    robotsDrawn() { return [...document.querySelectorAll('.robot-g:not([display])')].map((g) => g.dataset.agent); },
    poseOf(agent) { return poseAt(agent, V.t); },
  });

  openSocket();
  requestAnimationFrame(tick);
})();
