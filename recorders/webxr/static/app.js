// G1 teleop WebXR page: sends both controllers every XR frame over a secure WebSocket, shows the
// session's status, plays the server's haptic requests. Without WebXR it offers a mouse-driven
// virtual controller that sends the same messages. The protocol is documented in
// recorders/webxr/protocol.py; positions are the grip space in 'local-floor' (y up, metres),
// orientations xyzw as WebXR gives them, times in ms on this page's performance.now() clock.

const $ = (id) => document.getElementById(id);
const VIRTUAL_HZ = 72;
const PAGE_PING_MS = 1000;
const MAX_BUFFERED = 16384; // bytes queued in the socket: beyond this, drop frames (fresh wins)

const state = {
  ws: null,
  connected: false,
  closeInfo: '',
  seq: 0,
  sent: 0,
  skipped: 0,
  pingId: 0,
  pageRttMs: null,
  status: null,
  haptics: { engage: 0, warn: 0, last: '' },
  mode: 'none', // 'immersive-vr' | 'immersive-ar' | 'virtual' | 'none'
  gamepads: { left: null, right: null },
  xrSupport: '',
  retryMs: 500,
};
window.teleop = state; // for debugging from the browser console (and the page's own tests)

// ------------------------------------------------------------------------------- socket
function socketUrl() {
  const u = new URL('ws', location.href);
  u.protocol = 'wss:';
  u.search = '';
  u.hash = '';
  return u.href;
}

function connect() {
  const ws = new WebSocket(socketUrl());
  state.ws = ws;
  setConn('wait', 'connecting…');
  ws.onopen = () => {
    state.connected = true;
    state.retryMs = 500;
    state.closeInfo = '';
    setConn('on', 'connected');
    send({ type: 'hello', mode: state.mode, agent: navigator.userAgent });
  };
  ws.onmessage = (ev) => {
    let msg;
    try { msg = JSON.parse(ev.data); } catch { return; }
    onServerMessage(msg);
  };
  ws.onclose = (ev) => {
    state.connected = false;
    state.ws = null;
    const why = ev.reason ? `${ev.code} ${ev.reason}` : `${ev.code}`;
    state.closeInfo = why;
    const policy = ev.code === 1008;
    setConn('off', policy ? `refused: ${ev.reason || 'policy'}` : `disconnected (${why}), retrying…`);
    if (ev.code === 1001 && ev.reason === 'session finished') {
      setConn('off', 'session finished');
      return;
    }
    setTimeout(connect, policy ? 5000 : state.retryMs);
    state.retryMs = Math.min(5000, state.retryMs * 2);
  };
}

function send(obj) {
  const ws = state.ws;
  if (!ws || ws.readyState !== WebSocket.OPEN) return false;
  if (obj.type === 'frame' && ws.bufferedAmount > MAX_BUFFERED) {
    state.skipped += 1;
    return false;
  }
  ws.send(JSON.stringify(obj));
  if (obj.type === 'frame') state.sent += 1;
  return true;
}

function onServerMessage(msg) {
  switch (msg.type) {
    case 'ping': // the server's clock probe: answer at once with our clock
      send({ type: 'pong', id: msg.id, s: msg.s, c: performance.now() });
      break;
    case 'pong': // our own round-trip probe came back
      if (typeof msg.c === 'number') state.pageRttMs = performance.now() - msg.c;
      break;
    case 'status':
      state.status = msg;
      renderStatus();
      break;
    case 'haptic':
      pulse(msg.hand, msg.intensity, msg.duration_ms, msg.reason);
      break;
    default:
      break;
  }
}

setInterval(() => {
  state.pingId += 1;
  send({ type: 'ping', id: state.pingId, c: performance.now() });
}, PAGE_PING_MS);

// ------------------------------------------------------------------------------- status
function setConn(cls, text) {
  const el = $('conn');
  el.className = `pill ${cls}`;
  el.textContent = text;
}

const fmt = (v, unit = ' ms') => (v === null || v === undefined ? '–' : `${v.toFixed(1)}${unit}`);

function renderStatus() {
  const s = state.status;
  if (!s) return;
  const ep = s.episode || {};
  const words = {
    waiting: 'waiting: press A to start',
    running: `recording, ${(ep.t || 0).toFixed(1)} s`,
    ended: `ended: ${ep.outcome === 'save' ? 'saved' : ep.outcome}`,
    finished: `session finished${ep.outcome ? `, last episode ${ep.outcome === 'save' ? 'saved' : ep.outcome}` : ''}`,
    idle: 'idle',
  };
  let text = `#${ep.index} ${words[ep.state] || ep.state}`;
  if (ep.marked) text += `, marked ${ep.marked}`;
  if (ep.success) text += ' · task success';
  $('episode').textContent = text;
  const e = s.engaged || [false, false];
  $('clutch').textContent = `left ${e[0] ? 'ENGAGED' : 'released'} · right ${e[1] ? 'ENGAGED' : 'released'}`;
  const h = s.held || [false, false];
  const safety = $('safety');
  safety.textContent = h[0] || h[1] ? `holding ${h[0] ? 'left ' : ''}${h[1] ? 'right' : ''}` : 'ok';
  safety.className = h[0] || h[1] ? 'warn' : 'ok';
  $('latency').textContent =
    `frame→server ${fmt(s.frame_to_receipt_ms)} · server→command ${fmt(s.receipt_to_tick_end_ms)}` +
    ` · round trip ${fmt(s.rtt_ms ?? state.pageRttMs)}`;
  $('counts').textContent = `${state.sent} sent · ${s.dropped} dropped by the server` +
    (state.skipped ? ` · ${state.skipped} skipped (congested)` : '');
}

setInterval(() => {
  const hp = state.haptics;
  $('haptics').textContent = `${hp.engage} engage · ${hp.warn} warnings${hp.last ? ` (last: ${hp.last})` : ''}`;
  if (state.mode === 'virtual') renderVirtual();
}, 200);

// ------------------------------------------------------------------------------- haptics
function pulse(hand, intensity, durationMs, reason) {
  if (reason === 'engage') state.haptics.engage += 1; else state.haptics.warn += 1;
  state.haptics.last = `${hand} ${reason}`;
  if (state.mode === 'virtual') {
    flash(reason);
    return;
  }
  const gp = state.gamepads[hand];
  if (!gp) return;
  const amp = Math.max(0, Math.min(1, Number(intensity) || 0));
  const ms = Math.max(1, Math.min(1000, Number(durationMs) || 50));
  try {
    if (gp.hapticActuators && gp.hapticActuators.length) gp.hapticActuators[0].pulse(amp, ms);
    else if (gp.vibrationActuator) {
      gp.vibrationActuator.playEffect('dual-rumble', { duration: ms, strongMagnitude: amp });
    }
  } catch (err) {
    console.warn('haptic pulse failed', err);
  }
}

// ------------------------------------------------------------------------------- WebXR
const clamp01 = (v) => (Number.isFinite(v) ? Math.min(1, Math.max(0, v)) : 0);
const emptyHand = () => ({
  p: null, q: null, grip: 0, trigger: 0, buttons: [], tracked: false, emulated: false,
});

// Quest (xr-standard mapping): 0 trigger, 1 squeeze (grip), 3 thumbstick press, 4 A/X, 5 B/Y.
function readHand(side, pose, gamepad) {
  const b = gamepad.buttons;
  const value = (i) => (b[i] ? clamp01(b[i].value) : 0);
  const pressed = (i) => !!(b[i] && b[i].pressed);
  const buttons = [];
  if (pressed(3)) buttons.push('thumbstick');
  if (pressed(4)) buttons.push(side === 'left' ? 'X' : 'A');
  if (pressed(5)) buttons.push(side === 'left' ? 'Y' : 'B');
  const hand = { ...emptyHand(), grip: value(1), trigger: value(0), buttons };
  if (pose) {
    const { position: p, orientation: o } = pose.transform;
    const vals = [p.x, p.y, p.z, o.x, o.y, o.z, o.w];
    if (vals.every(Number.isFinite)) {
      hand.p = [p.x, p.y, p.z];
      hand.q = [o.x, o.y, o.z, o.w];
      hand.tracked = true;
      hand.emulated = !!pose.emulatedPosition;
    }
  }
  return hand;
}

const xr = { session: null, refSpace: null, gl: null };

async function checkXR() {
  const el = $('xr-support');
  if (!window.isSecureContext) {
    el.textContent = 'This page is not a secure context, so WebXR is off. Open it over https.';
  }
  if (!navigator.xr) {
    noXR('This browser has no WebXR (navigator.xr is missing).');
    return;
  }
  let vr = false;
  let ar = false;
  try { vr = await navigator.xr.isSessionSupported('immersive-vr'); } catch { vr = false; }
  try { ar = await navigator.xr.isSessionSupported('immersive-ar'); } catch { ar = false; }
  if (!vr && !ar) {
    noXR('WebXR is here, but this browser or device cannot start an immersive session.');
    return;
  }
  state.xrSupport = vr ? 'immersive-vr' : 'immersive-ar';
  el.textContent = 'WebXR ready. Put the headset on and enter the immersive session.';
  $('enter-vr').disabled = !vr;
  $('enter-ar').hidden = !ar;
}

function noXR(why) {
  $('xr-support').innerHTML = '';
  $('xr-support').append(
    document.createTextNode(`${why} You can still try the pipeline with the virtual controller `),
    Object.assign(document.createElement('b'), { textContent: 'below' }),
    document.createTextNode(': no headset needed.'),
  );
  $('enter-vr').disabled = true;
  startVirtual();
}

async function enterXR(mode) {
  if (xr.session) return;
  stopVirtual();
  const init = { requiredFeatures: ['local-floor'] };
  if (mode === 'immersive-ar') {
    init.optionalFeatures = ['dom-overlay'];
    init.domOverlay = { root: $('panel') };
  }
  let session;
  try {
    session = await navigator.xr.requestSession(mode, init);
  } catch (err) {
    $('xr-support').textContent = `Could not start ${mode}: ${err.message || err}`;
    return;
  }
  const canvas = document.createElement('canvas');
  const gl = canvas.getContext('webgl', { xrCompatible: true, antialias: false, alpha: mode === 'immersive-ar' });
  if (!gl) {
    $('xr-support').textContent = 'No WebGL context: the immersive session cannot draw.';
    await session.end();
    return;
  }
  xr.gl = gl;
  session.updateRenderState({ baseLayer: new XRWebGLLayer(session, gl) });
  xr.refSpace = await session.requestReferenceSpace('local-floor');
  xr.session = session;
  state.mode = mode;
  state.seq = state.seq || 0;
  send({ type: 'hello', mode, agent: navigator.userAgent });
  session.addEventListener('end', () => {
    xr.session = null;
    state.mode = 'none';
    state.gamepads = { left: null, right: null };
    $('xr-support').textContent = 'The immersive session ended. Enter again to continue.';
  });
  session.requestAnimationFrame(onXRFrame);
}

function onXRFrame(time, frame) {
  const session = frame.session;
  session.requestAnimationFrame(onXRFrame);
  const hands = { left: emptyHand(), right: emptyHand() };
  const pads = { left: null, right: null };
  for (const src of session.inputSources) {
    const side = src.handedness;
    if ((side !== 'left' && side !== 'right') || !src.gripSpace || !src.gamepad) continue;
    const pose = frame.getPose(src.gripSpace, xr.refSpace);
    hands[side] = readHand(side, pose, src.gamepad);
    pads[side] = src.gamepad;
  }
  state.gamepads = pads;
  send({ type: 'frame', seq: state.seq++, t: time, left: hands.left, right: hands.right });
  draw(session);
}

// Inside the headset the DOM is not visible (except in passthrough with dom-overlay): the
// background colour tells the state. Red: no server; amber: waiting for A; blue: recording;
// green: an arm is engaged; grey: episode ended.
function draw(session) {
  const gl = xr.gl;
  const layer = session.renderState.baseLayer;
  if (!gl || !layer) return;
  gl.bindFramebuffer(gl.FRAMEBUFFER, layer.framebuffer);
  const s = state.status;
  let c = [0.35, 0.05, 0.05];
  if (state.connected && s) {
    const st = s.episode ? s.episode.state : '';
    const eng = s.engaged && (s.engaged[0] || s.engaged[1]);
    if (st === 'waiting') c = [0.35, 0.25, 0.02];
    else if (st === 'running') c = eng ? [0.05, 0.3, 0.08] : [0.04, 0.1, 0.3];
    else c = [0.15, 0.15, 0.15];
  }
  gl.clearColor(c[0], c[1], c[2], state.mode === 'immersive-ar' ? 0.3 : 1);
  gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
}

$('enter-vr').addEventListener('click', () => enterXR('immersive-vr'));
$('enter-ar').addEventListener('click', () => enterXR('immersive-ar'));
$('use-virtual').addEventListener('click', () => startVirtual());

// ------------------------------------------------------------------------------- virtual controller
const V = {
  timer: null,
  active: 'right',
  hands: {
    left: { p: [-0.2, 1.1, -0.35], grip: false, trigger: false },
    right: { p: [0.2, 1.1, -0.35], grip: false, trigger: false },
  },
  down: new Set(), // face buttons whose key is down
  latch: new Map(), // button → frames it stays pressed at least (so a quick tap is never lost)
  space: false,
  drag: null,
};
const M_PER_PX = 0.002;
const WHEEL_M = 0.01;
window.teleopVirtual = V;

function startVirtual() {
  if (V.timer || xr.session) return;
  $('virtual').hidden = false;
  state.mode = 'virtual';
  send({ type: 'hello', mode: 'virtual', agent: navigator.userAgent });
  V.timer = setInterval(virtualFrame, 1000 / VIRTUAL_HZ);
  $('pad').focus();
}

function stopVirtual() {
  if (V.timer) clearInterval(V.timer);
  V.timer = null;
}

function virtualHand(side) {
  const h = V.hands[side];
  const mine = side === 'left' ? ['X', 'Y'] : ['A', 'B'];
  const buttons = mine.filter((b) => V.down.has(b) || (V.latch.get(b) || 0) > 0);
  const grip = h.grip || (V.space && V.active === side);
  return {
    p: [...h.p], q: [0, 0, 0, 1], grip: grip ? 1 : 0, trigger: h.trigger ? 1 : 0,
    buttons, tracked: true, emulated: false,
  };
}

function virtualFrame() {
  send({
    type: 'frame', seq: state.seq++, t: performance.now(),
    left: virtualHand('left'), right: virtualHand('right'),
  });
  for (const [b, n] of V.latch) {
    if (n <= 1) V.latch.delete(b); else V.latch.set(b, n - 1);
  }
}

function renderVirtual() {
  const canvas = $('pad');
  const ctx = canvas.getContext('2d');
  const W = canvas.width;
  const H = canvas.height;
  ctx.fillStyle = '#0d0f12';
  ctx.fillRect(0, 0, W, H);
  ctx.strokeStyle = '#2a2e35';
  ctx.beginPath();
  ctx.moveTo(W / 2, 0); ctx.lineTo(W / 2, H); ctx.moveTo(0, H / 2); ctx.lineTo(W, H / 2);
  ctx.stroke();
  for (const side of ['left', 'right']) {
    const h = V.hands[side];
    const x = W / 2 + h.p[0] / M_PER_PX;
    const y = H / 2 - (h.p[1] - 1.1) / M_PER_PX;
    const r = Math.max(4, 14 + (-0.35 - h.p[2]) * 40); // further away: larger
    ctx.beginPath();
    ctx.arc(x, y, r, 0, 2 * Math.PI);
    ctx.fillStyle = virtualHand(side).grip ? '#3fb950' : side === V.active ? '#58a6ff' : '#555b63';
    ctx.fill();
    ctx.fillStyle = '#e8e8e8';
    ctx.fillText(side[0].toUpperCase(), x - 3, y + 4);
  }
  const a = V.hands[V.active];
  $('vstate').textContent =
    `${V.active} hand · x ${a.p[0].toFixed(3)} y ${a.p[1].toFixed(3)} z ${a.p[2].toFixed(3)} m · ` +
    `grip ${virtualHand(V.active).grip ? 'on' : 'off'} · trigger ${a.trigger ? 'on' : 'off'}`;
}

function flash(reason) {
  const pad = $('pad');
  pad.style.borderColor = reason === 'engage' ? '#3fb950' : '#f85149';
  setTimeout(() => { pad.style.borderColor = ''; }, 150);
}

const pad = $('pad');
pad.addEventListener('pointerdown', (ev) => {
  pad.setPointerCapture(ev.pointerId);
  V.drag = { x: ev.clientX, y: ev.clientY };
});
pad.addEventListener('pointermove', (ev) => {
  if (!V.drag) return;
  const scale = pad.width / pad.getBoundingClientRect().width; // CSS px → canvas px
  const h = V.hands[V.active];
  h.p[0] += (ev.clientX - V.drag.x) * scale * M_PER_PX;
  h.p[1] -= (ev.clientY - V.drag.y) * scale * M_PER_PX;
  V.drag = { x: ev.clientX, y: ev.clientY };
});
const endDrag = () => { V.drag = null; };
pad.addEventListener('pointerup', endDrag);
pad.addEventListener('pointercancel', endDrag);
pad.addEventListener('wheel', (ev) => {
  ev.preventDefault();
  V.hands[V.active].p[2] += Math.sign(ev.deltaY) * WHEEL_M; // wheel down: towards you (+z)
}, { passive: false });

const FACE = { a: 'A', b: 'B', x: 'X', y: 'Y' };
window.addEventListener('keydown', (ev) => {
  if (state.mode !== 'virtual' || ev.ctrlKey || ev.metaKey || ev.altKey) return;
  const k = ev.key.toLowerCase();
  if (k === '1') V.active = 'left';
  else if (k === '2') V.active = 'right';
  else if (k === 'g' && !ev.repeat) V.hands[V.active].grip = !V.hands[V.active].grip;
  else if (k === 't' && !ev.repeat) V.hands[V.active].trigger = !V.hands[V.active].trigger;
  else if (k === ' ') V.space = true;
  else if (FACE[k]) {
    V.down.add(FACE[k]);
    V.latch.set(FACE[k], 3);
  } else return;
  ev.preventDefault();
});
window.addEventListener('keyup', (ev) => {
  const k = ev.key.toLowerCase();
  if (k === ' ') V.space = false;
  else if (FACE[k]) V.down.delete(FACE[k]);
});

connect();
checkXR();
