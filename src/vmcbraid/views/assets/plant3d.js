/* The dashboard's 3D view: the plant in space drawn with three.js (vendored in vendor/three,
 * loaded as an ES module with an import map: vmcbraid.views.dashboard3d.HEAD).
 *
 * The server sends one frame per moment (vmcbraid.views.view3d.frame_of_figure): meshes
 * (positions, triangle indices, a value per vertex on a colour scale or one colour),
 * markers (positions, colours, sizes, symbols, hover texts, node ids), labels, legend
 * entries, the axes' ranges and ticks and the colour bar. This file draws it with three.js
 * (BufferGeometry per object: a new frame replaces only the buffers), the camera is three's
 * OrbitControls (drag: orbit, right drag: pan, wheel: zoom) and stays put from one frame to
 * the next; the labels, tick labels, legend, colour bar and hover box are HTML over the
 * canvas. Hover and click find the nearest marker on the screen (within 10 px).
 *
 * window.vmcbraid3d.show(id, frame) draws ``frame`` in the element ``id``; the element's
 * __plant3d property is the view (its .state() tells tests what is drawn). Each drawing
 * dispatches the event "plant3d-drawn" on the element. A click on a marker sets the
 * data of the store "<id>-click" to {points: [{customdata: node}]}.
 */
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

THREE.ColorManagement.enabled = false; // colours as given (#rrggbb), as Plotly draws them

// marker symbols: 0 square, 1 circle, 2 diamond, 3 x, 4 open diamond; a dark outline
const POINT_VS = `
attribute vec3 color; attribute float size; attribute float symbol;
uniform float ratio; varying vec3 vc; varying float vk; varying float vs;
void main() {
  vc = color; vk = symbol;
  vs = (1.1 * size + 2.0) * ratio * ((symbol > 1.5 && symbol < 2.5) || symbol > 3.5 ? 1.5 : 1.0);
  gl_PointSize = vs;
  gl_Position = projectionMatrix * modelViewMatrix * vec4(position, 1.0);
}`;
const POINT_FS = `
varying vec3 vc; varying float vk; varying float vs; uniform vec4 line;
void main() {
  vec2 q = 2.0 * gl_PointCoord - 1.0; float e;
  if (vk < 0.5) e = max(abs(q.x), abs(q.y));
  else if (vk < 1.5) e = length(q);
  else if (vk < 2.5) e = abs(q.x) + abs(q.y);
  else if (vk < 3.5) { float a = abs(abs(q.x) - abs(q.y)) * 0.7071; if (a > 0.22 || length(q) > 1.0) discard;
                       gl_FragColor = vec4(vc, 1.0); return; }
  else { e = abs(q.x) + abs(q.y); if (e > 1.0 || e < 0.55) discard; gl_FragColor = vec4(vc, 1.0); return; }
  if (e > 1.0) discard;
  float w = 2.0 * line.a / vs;
  gl_FragColor = e > 1.0 - w ? vec4(line.rgb, 1.0) : vec4(vc, 1.0);
}`;

function hex(c) {
  const h = (c || "#888888").replace("#", "");
  return [parseInt(h.slice(0, 2), 16) / 255, parseInt(h.slice(2, 4), 16) / 255, parseInt(h.slice(4, 6), 16) / 255];
}

function decode(a, Type) {
  // a Plotly-style typed array {dtype, bdata} or a plain list
  if (a == null) return new Type(0);
  if (Array.isArray(a)) return Type.from(a);
  const bin = atob(a.bdata);
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  const T = { f4: Float32Array, u2: Uint16Array, u4: Uint32Array, u1: Uint8Array }[a.dtype] || Type;
  const out = new T(bytes.buffer);
  return out instanceof Type ? out : Type.from(out);
}


const V3 = (p) => new THREE.Vector3(p[0], p[1], p[2]);

function scaleTable(scale) {
  // the colour scale sampled at 256 points (as Plotly samples it into a texture)
  const stops = scale.map(([x, c]) => [x, hex(c)]), out = new Float32Array(256 * 3);
  for (let i = 0; i < 256; i++) {
    const x = i / 255; let k = 1;
    while (k < stops.length - 1 && stops[k][0] < x) k++;
    const [x0, c0] = stops[k - 1], [x1, c1] = stops[k];
    const f = x1 > x0 ? Math.min(Math.max((x - x0) / (x1 - x0), 0), 1) : 0;
    for (let j = 0; j < 3; j++) out[3 * i + j] = c0[j] + f * (c1[j] - c0[j]);
  }
  return out;
}

class View {
  constructor(el) {
    this.el = el;
    el.style.position = el.style.position || "relative";
    this.overlay = document.createElement("div");
    this.overlay.className = "plant3d-overlay";
    Object.assign(this.overlay.style, { position: "absolute", left: "0", top: "0", right: "0", bottom: "0",
      pointerEvents: "none", overflow: "hidden", font: "12px 'DejaVu Sans', Arial, sans-serif" });
    this.legend = document.createElement("div");
    this.legend.className = "legend plant3d-legend";
    Object.assign(this.legend.style, { position: "absolute", left: "4px", top: "4px", padding: "3px 6px",
      background: "rgba(255,255,255,0.7)", font: "12px 'DejaVu Sans', Arial, sans-serif", color: "#2a3f5f" });
    this.colorbar = document.createElement("div");
    this.colorbar.className = "colorbar plant3d-colorbar";
    Object.assign(this.colorbar.style, { position: "absolute", right: "8px", font: "12px 'DejaVu Sans', Arial, sans-serif",
      color: "#2a3f5f", pointerEvents: "none" });
    this.tip = document.createElement("div");
    this.tip.className = "plant3d-hover";
    Object.assign(this.tip.style, { position: "absolute", display: "none", pointerEvents: "none", background: "#fff",
      border: "1px solid #444", padding: "2px 5px", font: "12px 'DejaVu Sans', Arial, sans-serif",
      whiteSpace: "pre", color: "#222", zIndex: "3" });
    this.ratio = Math.max(1, Math.min(2, window.devicePixelRatio || 1));
    try {
      this.renderer = new THREE.WebGLRenderer({ antialias: false, alpha: false });
    } catch (err) {
      el.textContent = "This browser cannot draw WebGL: the 3D view needs it.";
      return;
    }
    this.renderer.setPixelRatio(this.ratio);
    this.renderer.outputColorSpace = THREE.LinearSRGBColorSpace;
    this.canvas = this.renderer.domElement;
    this.canvas.className = "plant3d-canvas";
    Object.assign(this.canvas.style, { position: "absolute", left: "0", top: "0", width: "100%", height: "100%" });
    el.append(this.canvas, this.overlay, this.legend, this.colorbar, this.tip);
    this.gl = this.renderer.getContext();
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.01, 100);
    this.camera.up.set(0, 0, 1);
    this.scene.add(this.camera);
    // the figure's lighting (ambient 0.55, diffuse 0.7); three's lights are physical units:
    // an intensity of pi lights a white surface white
    this.ambient = new THREE.AmbientLight(0xffffff, 0.55 * Math.PI);
    this.light = new THREE.DirectionalLight(0xffffff, 0.7 * Math.PI);
    this.light.position.set(0.3, 0.6, 1.0); // a head light, above and right of the eye
    this.camera.add(this.light, this.light.target);
    this.scene.add(this.ambient);
    this.controls = new OrbitControls(this.camera, this.canvas);
    this.controls.screenSpacePanning = true;
    this.controls.addEventListener("change", () => this.draw());
    this.objects = []; this.hidden = new Set(); this.frame = null; this.homed = false;
    this.walls = new THREE.Group(); this.walls.renderOrder = -1; this.scene.add(this.walls);
    this.listen();
    new ResizeObserver(() => this.draw()).observe(el);
  }

  // --- a new frame: its objects' buffers replaced, the same camera ---------------------
  show(frame) {
    if (!this.renderer) return;
    this.frame = frame;
    const old = new Map(this.objects.map(o => [o.kind + ":" + o.spec.name, o]));
    const next = [];
    for (const m of frame.meshes) next.push(this.mesh(m, old.get("mesh:" + m.name)));
    for (const s of frame.markers) next.push(this.points(s, old.get("points:" + s.name)));
    const kept = new Set(next.map(o => o.obj));
    for (const o of this.objects) if (!kept.has(o.obj)) { this.scene.remove(o.obj); o.obj.geometry.dispose(); o.obj.material.dispose(); }
    this.objects = next;
    const lo = frame.axes.ranges.map(r => r[0]), hi = frame.axes.ranges.map(r => r[1]);
    const key = JSON.stringify([lo, hi, frame.axes.ticks]);
    this.box = { lo, hi, centre: lo.map((v, k) => (v + hi[k]) / 2), radius: 0.5 * Math.hypot(...hi.map((v, k) => v - lo[k])) };
    if (key !== this.boxKey) { this.gridWalls(); this.boxKey = key; }
    if (!this.homed) { this.home(); this.homed = true; }
    this.legendHTML();
    this.colorbarHTML();
    this.draw();
  }

  mesh(m, o) {
    const pos = decode(m.positions, Float32Array), idx = decode(m.indices, Uint32Array);
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.BufferAttribute(pos, 3));
    g.setIndex(new THREE.BufferAttribute(idx, 1));
    g.computeVertexNormals();
    let value = null;
    if (m.values) {
      value = decode(m.values, Float32Array);
      const table = scaleTable(m.colorscale), col = new Float32Array(pos.length), span = (m.cmax - m.cmin) || 1;
      for (let i = 0; i < value.length; i++) {
        const k = 3 * Math.round(255 * Math.min(Math.max((value[i] - m.cmin) / span, 0), 1));
        col[3 * i] = table[k]; col[3 * i + 1] = table[k + 1]; col[3 * i + 2] = table[k + 2];
      }
      g.setAttribute("color", new THREE.BufferAttribute(col, 3));
    }
    const see = m.opacity < 1;
    if (!o) {
      const L = m.lighting || { ambient: 0.8, diffuse: 0.3, specular: 0 };
      const mat = new THREE.MeshPhongMaterial({ vertexColors: !!m.values, color: 0xffffff,
        transparent: see, opacity: m.opacity, depthWrite: !see, side: THREE.DoubleSide,
        shininess: 20, specular: new THREE.Color(L.specular, L.specular, L.specular) });
      if (!m.values) mat.color.setRGB(...hex(m.color));
      o = { kind: "mesh", obj: new THREE.Mesh(g, mat) };
      this.scene.add(o.obj);
    } else {
      o.obj.geometry.dispose();
      o.obj.geometry = g;
    }
    Object.assign(o, { spec: m, vertices: pos.length / 3, value });
    return o;
  }

  points(s, o) {
    const pos = decode(s.positions, Float32Array), n = pos.length / 3;
    const col = new Float32Array(3 * n), size = new Float32Array(n), sym = new Float32Array(n);
    const cols = Array.isArray(s.color) ? s.color : null, one = hex(cols ? null : s.color);
    for (let i = 0; i < n; i++) {
      col.set(cols ? hex(cols[i]) : one, 3 * i);
      size[i] = Array.isArray(s.size) ? s.size[i] : s.size;
      sym[i] = Array.isArray(s.symbol) ? s.symbol[i] : s.symbol;
    }
    const g = new THREE.BufferGeometry();
    g.setAttribute("position", new THREE.BufferAttribute(pos, 3));
    g.setAttribute("color", new THREE.BufferAttribute(col, 3));
    g.setAttribute("size", new THREE.BufferAttribute(size, 1));
    g.setAttribute("symbol", new THREE.BufferAttribute(sym, 1));
    if (!o) {
      const lc = hex(s.line ? s.line.color : "#333333");
      // (a hover-only point, a shade's middle, is picked but not drawn)
      const mat = new THREE.ShaderMaterial({ vertexShader: POINT_VS, fragmentShader: POINT_FS,
        uniforms: { ratio: { value: this.ratio }, line: { value: new THREE.Vector4(...lc, s.line ? s.line.width : 0) } } });
      o = { kind: "points", obj: new THREE.Points(g, mat) };
      o.obj.userData.hoverOnly = !!s.hover_only;
      this.scene.add(o.obj);
    } else {
      o.obj.geometry.dispose();
      o.obj.geometry = g;
    }
    Object.assign(o, { spec: s, count: n, pos });
    return o;
  }

  gridWalls() {
    // per axis and side: the wall (a quad in its background colour) and its white grid
    // lines at the other axes' ticks; only the walls behind the structure are shown
    for (const c of [...this.walls.children]) { c.geometry.dispose(); c.material.dispose(); this.walls.remove(c); }
    const { lo, hi } = this.box, ticks = this.frame.axes.ticks;
    for (let a = 0; a < 3; a++) for (const side of [0, 1]) {
      const b = (a + 1) % 3, c = (a + 2) % 3, at = side ? hi[a] : lo[a];
      const P = (u, v) => { const q = [0, 0, 0]; q[a] = at; q[b] = u; q[c] = v; return q; };
      const quad = [P(lo[b], lo[c]), P(hi[b], lo[c]), P(hi[b], hi[c]), P(lo[b], lo[c]), P(hi[b], hi[c]), P(lo[b], hi[c])];
      const lines = [];
      for (const t of ticks[b]) lines.push(P(t, lo[c]), P(t, hi[c]));
      for (const t of ticks[c]) lines.push(P(lo[b], t), P(hi[b], t));
      const wg = new THREE.BufferGeometry();
      wg.setAttribute("position", new THREE.BufferAttribute(new Float32Array(quad.flat()), 3));
      const wall = new THREE.Mesh(wg, new THREE.MeshBasicMaterial({ side: THREE.DoubleSide, depthTest: false, depthWrite: false }));
      wall.material.color.setRGB(...hex(this.frame.axes.backgrounds[a]));
      wall.renderOrder = -2;
      const lg = new THREE.BufferGeometry();
      lg.setAttribute("position", new THREE.BufferAttribute(new Float32Array(lines.flat()), 3));
      const grid = new THREE.LineSegments(lg, new THREE.LineBasicMaterial({ color: 0xffffff, depthTest: false, depthWrite: false }));
      grid.renderOrder = -1;
      wall.userData = grid.userData = { axis: a, side };
      this.walls.add(wall, grid);
    }
  }

  home() {
    const e = new THREE.Vector3(...this.frame.camera.eye).normalize();
    const c = V3(this.box.centre);
    this.controls.target.copy(c);
    this.camera.position.copy(c.clone().addScaledVector(e, 2.6 * this.box.radius));
    this.camera.near = this.box.radius / 50; this.camera.far = this.box.radius * 50;
    this.camera.updateProjectionMatrix();
    this.controls.update();
    this.controls.saveState();
  }

  legendHTML() {
    const items = this.frame.legend;
    this.legend.style.display = items.length ? "block" : "none";
    this.legend.replaceChildren(...items.map(it => {
      const row = document.createElement("div");
      row.className = "traces plant3d-legend-item";
      row.dataset.group = it.group;
      Object.assign(row.style, { cursor: "pointer", whiteSpace: "nowrap", pointerEvents: "auto",
        opacity: this.hidden.has(it.group) ? "0.4" : "1" });
      const sw = document.createElement("span");
      Object.assign(sw.style, { display: "inline-block", width: "10px", height: "10px", marginRight: "6px",
        background: it.symbol === "diamond-open" ? "transparent" : it.color,
        border: `${it.symbol === "diamond-open" ? 2 : 1}px solid ${it.symbol === "diamond-open" ? it.color : "#555"}`,
        verticalAlign: "middle", boxSizing: "border-box",
        transform: (it.symbol || "").startsWith("diamond") ? "rotate(45deg) scale(0.8)" : "" });
      const text = document.createElement("span"); text.className = "legendtext"; text.textContent = it.name;
      row.append(sw, text);
      row.addEventListener("click", () => {
        if (this.hidden.has(it.group)) this.hidden.delete(it.group); else this.hidden.add(it.group);
        row.style.opacity = this.hidden.has(it.group) ? "0.4" : "1";
        this.draw();
      });
      return row;
    }));
  }

  colorbarHTML() {
    const cb = this.frame.colorbar;
    const stops = cb.colorscale.map(([x, c]) => `${c} ${(100 * x).toFixed(1)}%`).join(", ");
    const bar = `<div style="position:relative;width:${cb.thickness}px;height:100%;background:linear-gradient(to top, ${stops})"></div>`;
    const ticks = cb.tickvals.map(v => `<span style="position:absolute;left:${cb.thickness + 4}px;bottom:${100 * v}%;` +
      `transform:translateY(50%)">${v}</span>`).join("");
    this.colorbar.innerHTML = `<div style="text-align:left;margin-bottom:4px">${cb.title}</div>` +
      `<div style="position:relative;height:calc(100% - 20px);width:${cb.thickness + 34}px">${bar}${ticks}</div>`;
    this.colorbar.style.height = `${100 * cb.len}%`;
    this.colorbar.style.top = `${50 * (1 - cb.len)}%`;
  }


  project(p) {
    // where point p is on the canvas (CSS pixels) and whether it is in front of the eye
    const v = V3(p).project(this.camera);
    return [(v.x + 1) / 2 * this.size.w, (1 - v.y) / 2 * this.size.h, v.z < 1 ? 1 : -1];
  }

  listen() {
    const cv = this.canvas;
    let down = null;
    cv.addEventListener("contextmenu", e => e.preventDefault());
    cv.addEventListener("pointerdown", e => { down = { x: e.clientX, y: e.clientY }; });
    cv.addEventListener("pointermove", e => { if (!down) this.hover(e); });
    cv.addEventListener("pointerup", e => {
      if (down && Math.abs(e.clientX - down.x) + Math.abs(e.clientY - down.y) <= 2) this.click(e);
      down = null;
    });
    cv.addEventListener("pointerleave", () => { this.tip.style.display = "none"; });
    cv.addEventListener("dblclick", () => { if (this.frame) this.controls.reset(); });
  }

  pick(e) {
    // the nearest marker within 10 px of the pointer, the nearer to the eye when tied
    if (!this.frame || !this.size) return null;
    const b = this.canvas.getBoundingClientRect(), mx = e.clientX - b.left, my = e.clientY - b.top;
    const eye = this.camera.position;
    let best = null;
    for (const o of this.objects) {
      if (o.kind !== "points" || this.hidden.has(o.spec.group) || !o.spec.text) continue;
      for (let i = 0; i < o.count; i++) {
        const p = [o.pos[3 * i], o.pos[3 * i + 1], o.pos[3 * i + 2]], s = this.project(p);
        if (s[2] <= 0) continue;
        const d = Math.hypot(s[0] - mx, s[1] - my), w = eye.distanceTo(V3(p));
        if (d <= 10 && (!best || d < best.d - 0.5 || (Math.abs(d - best.d) <= 0.5 && w < best.w)))
          best = { d, w, o, i, x: s[0], y: s[1] };
      }
    }
    return best;
  }

  hover(e) {
    const p = this.pick(e);
    if (!p) { this.tip.style.display = "none"; return; }
    const t = p.o.spec.text;
    this.tip.textContent = Array.isArray(t) ? t[p.i] : t;
    this.tip.style.display = "block";
    this.tip.style.left = `${p.x + 12}px`; this.tip.style.top = `${p.y - 10}px`;
  }

  click(e) {
    const p = this.pick(e);
    if (!p || !p.o.spec.customdata) return;
    const node = p.o.spec.customdata[p.i];
    const data = { points: [{ customdata: node, curveNumber: this.objects.indexOf(p.o), pointNumber: p.i }] };
    this.select(data);
  }

  select(data) {
    if (window.dash_clientside && window.dash_clientside.set_props)
      window.dash_clientside.set_props(this.el.id + "-click", { data });
  }


  // --- drawing ----------------------------------------------------------------------------
  draw() {
    if (!this.renderer || !this.frame) return;
    const r = this.el.getBoundingClientRect();
    this.size = { w: r.width, h: r.height };
    const w = Math.max(1, Math.round(r.width)), h = Math.max(1, Math.round(r.height));
    if (this.canvas.width !== Math.round(w * this.ratio) || this.canvas.height !== Math.round(h * this.ratio))
      this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    const bg = hex(this.frame.background);
    this.renderer.setClearColor(new THREE.Color(...bg), 1);
    const eye = this.camera.position.toArray(), { lo, hi } = this.box;
    for (const c of this.walls.children) {
      const a = c.userData.axis;
      c.visible = c.userData.side === (eye[a] > (lo[a] + hi[a]) / 2 ? 0 : 1);
    }
    for (const o of this.objects) o.obj.visible = !this.hidden.has(o.spec.group) && !o.obj.userData.hoverOnly;
    this.renderer.render(this.scene, this.camera);
    this.labels();
    this.el.dispatchEvent(new CustomEvent("plant3d-drawn"));
  }

  labels() {
    // the frame's labels, the axes' tick labels and titles as HTML at their projected points
    const out = [], { lo, hi } = this.box, eye = this.camera.position.toArray(), ax = this.frame.axes;
    const place = (p, text, cls, style) => {
      const s = this.project(p);
      if (s[2] <= 0) return;
      out.push({ x: s[0], y: s[1], text, cls, style });
    };
    for (const l of this.frame.labels) {
      if (this.hidden.has(l.group)) continue;
      place(l.position, l.text, "annotation-scene plant3d-label", l);
    }
    // x and y ticks along the floor's edges nearer the camera, z along the vertical edge on
    // the far x side and the near y side (as Plotly places them), a little outside the box
    const near = k => (Math.abs(eye[k] - lo[k]) < Math.abs(eye[k] - hi[k]) ? 0 : 1);
    const side = (k, which) => (which ? hi[k] : lo[k]);
    const out_ = (k, which, f) => (which ? 1 : -1) * f * (hi[k] - lo[k]);
    for (let a = 0; a < 3; a++) {
      const b = a === 0 ? 1 : 0, c = a === 2 ? 1 : 2;
      const wb = a === 2 ? 1 - near(0) : near(b), wc = a === 2 ? near(1) : 0;
      const base = [0, 0, 0];
      base[b] = side(b, wb) + out_(b, wb, 0.04);
      base[c] = side(c, wc) + (a === 2 ? out_(c, wc, 0.04) : 0);
      for (let i = 0; i < ax.ticks[a].length; i++) {
        const p = base.slice(); p[a] = ax.ticks[a][i];
        place(p, ax.ticktext[a][i], "plant3d-tick", { size: 11, colour: "#2a3f5f" });
      }
      const p = base.slice(); p[a] = (lo[a] + hi[a]) / 2;
      p[b] += out_(b, wb, 0.12);
      if (a === 2) p[c] += out_(c, wc, 0.12);
      place(p, ax.titles[a], "plant3d-axis-title", { size: 12, colour: "#2a3f5f" });
    }
    const nodes = out.map(l => {
      const d = document.createElement("div");
      d.className = l.cls;
      d.textContent = l.text;
      const st = l.style, shift = st.right ? `translate(9px, -50%)` : (l.cls.startsWith("annotation")
        ? "translate(-50%, calc(-100% - 9px))" : "translate(-50%, -50%)");
      Object.assign(d.style, { position: "absolute", left: `${l.x}px`, top: `${l.y}px`, transform: shift,
        whiteSpace: "nowrap", color: st.colour, fontSize: `${st.size}px` });
      return d;
    });
    this.overlay.replaceChildren(...nodes);
  }


  state() {
    // what is drawn, for tests: the objects' names, kinds, the markers' ids and positions
    const f = this.frame;
    if (!f) return null;
    const nodes = this.objects.find(o => o.kind === "points" && o.spec.name === "modules and leaves");
    const tubes = this.objects.find(o => o.kind === "mesh" && o.spec.name === "modules");
    const xyz = k => nodes ? Array.from(nodes.pos.filter((_, i) => i % 3 === k)) : [];
    const eye = this.camera.position.clone().sub(this.controls.target);
    return {
      names: this.objects.map(o => o.spec.name),
      drawn: this.objects.filter(o => !this.hidden.has(o.spec.group)).map(o => o.spec.name),
      types: this.objects.map(o => o.kind),
      ids: nodes ? nodes.spec.customdata.slice() : [],
      x: xyz(0), y: xyz(1), z: xyz(2),
      vertices: tubes ? tubes.vertices : 0,
      intensity: tubes && tubes.value ? Array.from(tubes.value) : [],
      transparent: this.objects.filter(o => o.kind === "mesh" && o.spec.opacity < 1).map(o => o.spec.name),
      labels: Array.from(this.overlay.querySelectorAll(".annotation-scene")).map(e => e.textContent),
      legend: f.legend.map(l => l.name),
      ratio: this.ratio, screen: window.devicePixelRatio, key: f.key,
      camera: { azimuth: Math.atan2(eye.y, eye.x), elevation: Math.asin(eye.z / eye.length()), distance: eye.length(),
                target: this.controls.target.toArray() },
    };
  }
}

function view(id) {
  const el = document.getElementById(id);
  if (!el) return null;
  if (!el.__plant3d) el.__plant3d = new View(el);
  return el.__plant3d;
}

const pending = (window.vmcbraid3d && window.vmcbraid3d.pending) || [];
window.vmcbraid3d = {
  // draw a frame sent by the server; returns its key
  show(id, frame) {
    const v = view(id);
    if (!v || !frame) return null;
    v.show(frame);
    return frame.key;
  },
  // keep the store of frames at the slider's marks ({poses, frames: {tenths: frame}})
  keep(id, store) {
    const v = view(id);
    if (v) v.store = store;
    return store && store.frames ? Object.keys(store.frames).length : 0;
  },
  // the slider moved to ``value`` (seconds): draw its frame from the store if it is there;
  // returns the frame (its key and caption) or null
  scrub(id, value, poses) {
    const v = view(id), s = v && v.store;
    if (value == null || !s || s.poses !== poses || !s.frames) return null;
    const f = s.frames[String(Math.round(value * 10))];
    if (!f) return null;
    v.show(f);
    return f;
  },
};
for (const [method, ...args] of pending) window.vmcbraid3d[method](...args);
