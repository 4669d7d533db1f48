/* The dashboard's 3D view: the plant in space drawn with plain WebGL (no library).
 *
 * The server sends one frame per moment (vmcbraid.views.view3d.scene_frame): meshes
 * (positions, triangle indices, a value per vertex on a colour scale or one colour),
 * markers (positions, colours, sizes, symbols, hover texts, node ids), labels, legend
 * entries, the axes' ranges and ticks and the colour bar. This file draws it in a canvas
 * with its labels, tick labels, legend, colour bar and hover box as HTML over it; orbit
 * (drag), pan (right or shift drag) and zoom (wheel) are its own and stay put from one
 * frame to the next. A new frame only replaces the buffers: no axes rebuilt, no picking
 * pass (hover and click find the nearest marker on the screen, on the CPU).
 *
 * window.vmcbraid3d.show(id, frame) draws ``frame`` in the element ``id``; the element's
 * __plant3d property is the view (its .state() tells tests what is drawn). Each drawing
 * dispatches the event "plant3d-drawn" on the element. A click on a marker sets the
 * data of the store "<id>-click" to {points: [{customdata: node}]}.
 */
(function () {
  "use strict";

  const MESH_VS = `
attribute vec3 p; attribute vec3 n; attribute float v;
uniform mat4 mvp; varying vec3 vn; varying float vv;
void main() { vn = n; vv = v; gl_Position = mvp * vec4(p, 1.0); }`;
  const MESH_FS = `
precision mediump float;
varying vec3 vn; varying float vv;
uniform sampler2D scale; uniform float useScale; uniform vec2 range; uniform vec3 color;
uniform float opacity; uniform vec3 light; uniform vec3 view; uniform vec4 lighting;
void main() {
  vec3 c = useScale > 0.5 ? texture2D(scale, vec2(clamp((vv - range.x) / (range.y - range.x), 0.0, 1.0), 0.5)).rgb
                          : color;
  float len = length(vn);
  vec3 nn = len > 0.0 ? vn / len : vec3(0.0, 0.0, 1.0);
  float d = abs(dot(nn, light));
  vec3 h = normalize(light + view);
  float s = pow(abs(dot(nn, h)), 1.0 / max(lighting.w * lighting.w, 0.01));
  gl_FragColor = vec4(c * (lighting.x + lighting.y * d) + lighting.z * s, opacity);
}`;
  const FLAT_VS = `
attribute vec3 p; uniform mat4 mvp;
void main() { gl_Position = mvp * vec4(p, 1.0); }`;
  const FLAT_FS = `
precision mediump float; uniform vec4 color;
void main() { gl_FragColor = color; }`;
  const POINT_VS = `
attribute vec3 p; attribute vec4 c; attribute float s; attribute float k;
uniform mat4 mvp; uniform float ratio; varying vec4 vc; varying float vk; varying float vs;
void main() { vc = c; vk = k; vs = (1.1 * s + 2.0) * ratio * (k > 1.5 && k < 2.5 || k > 3.5 ? 1.5 : 1.0); gl_PointSize = vs; gl_Position = mvp * vec4(p, 1.0); }`;
  // symbols: 0 square, 1 circle, 2 diamond, 3 x, 4 open diamond; a 1 px dark outline
  const POINT_FS = `
precision mediump float; varying vec4 vc; varying float vk; varying float vs; uniform vec4 line;
void main() {
  vec2 q = 2.0 * gl_PointCoord - 1.0; float e;
  if (vk < 0.5) e = max(abs(q.x), abs(q.y));
  else if (vk < 1.5) e = length(q);
  else if (vk < 2.5) e = abs(q.x) + abs(q.y);
  else if (vk < 3.5) { float a = abs(abs(q.x) - abs(q.y)) * 0.7071; if (a > 0.22 || length(q) > 1.0) discard;
                       gl_FragColor = vc; return; }
  else { e = abs(q.x) + abs(q.y); if (e > 1.0 || e < 0.55) discard; gl_FragColor = vc; return; }
  if (e > 1.0) discard;
  float w = 2.0 * line.a / vs;
  gl_FragColor = e > 1.0 - w ? vec4(line.rgb, 1.0) : vc;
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

  // --- 4x4 matrices, column-major -----------------------------------------------------
  function perspective(fovy, aspect, near, far) {
    const f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
    return [f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0];
  }
  function lookAt(e, c, up) {
    let z = sub(e, c); z = norm(z);
    let x = norm(cross(up, z)); const y = cross(z, x);
    return [x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0,
      -dot(x, e), -dot(y, e), -dot(z, e), 1];
  }
  function mul(a, b) {
    const o = new Array(16);
    for (let i = 0; i < 4; i++) for (let j = 0; j < 4; j++) {
      let s = 0; for (let k = 0; k < 4; k++) s += a[k * 4 + j] * b[i * 4 + k]; o[i * 4 + j] = s;
    }
    return o;
  }
  const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
  const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
  const scl = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const norm = a => { const l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; };

  function normals(pos, idx) {
    // per vertex: the sum of its triangles' normals (weighted by their area)
    const n = new Float32Array(pos.length);
    for (let t = 0; t < idx.length; t += 3) {
      const a = 3 * idx[t], b = 3 * idx[t + 1], c = 3 * idx[t + 2];
      const ux = pos[b] - pos[a], uy = pos[b + 1] - pos[a + 1], uz = pos[b + 2] - pos[a + 2];
      const vx = pos[c] - pos[a], vy = pos[c + 1] - pos[a + 1], vz = pos[c + 2] - pos[a + 2];
      const nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
      for (const k of [a, b, c]) { n[k] += nx; n[k + 1] += ny; n[k + 2] += nz; }
    }
    return n;
  }

  class View {
    constructor(el) {
      this.el = el;
      el.style.position = el.style.position || "relative";
      this.canvas = document.createElement("canvas");
      this.canvas.className = "plant3d-canvas";
      Object.assign(this.canvas.style, { position: "absolute", left: "0", top: "0", width: "100%", height: "100%" });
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
      el.append(this.canvas, this.overlay, this.legend, this.colorbar, this.tip);
      const gl = this.canvas.getContext("webgl", { antialias: false, premultipliedAlpha: false, alpha: false });
      if (!gl) { el.textContent = "This browser cannot draw WebGL: the 3D view needs it."; return; }
      this.gl = gl;
      gl.getExtension("OES_element_index_uint");
      this.mesh = this.program(MESH_VS, MESH_FS);
      this.flat = this.program(FLAT_VS, FLAT_FS);
      this.points = this.program(POINT_VS, POINT_FS);
      this.objects = []; this.hidden = new Set(); this.frame = null; this.camera = null;
      this.ratio = Math.max(1, Math.min(2, window.devicePixelRatio || 1));
      this.listen();
      new ResizeObserver(() => this.draw()).observe(el);
    }

    program(vs, fs) {
      const gl = this.gl, p = gl.createProgram();
      for (const [type, src] of [[gl.VERTEX_SHADER, vs], [gl.FRAGMENT_SHADER, fs]]) {
        const s = gl.createShader(type); gl.shaderSource(s, src); gl.compileShader(s);
        if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error("plant3d.js shader: " + gl.getShaderInfoLog(s));
        gl.attachShader(p, s);
      }
      gl.linkProgram(p);
      const info = { p, a: {}, u: {} };
      for (let i = 0; i < gl.getProgramParameter(p, gl.ACTIVE_ATTRIBUTES); i++) {
        const n = gl.getActiveAttrib(p, i).name; info.a[n] = gl.getAttribLocation(p, n);
      }
      for (let i = 0; i < gl.getProgramParameter(p, gl.ACTIVE_UNIFORMS); i++) {
        const n = gl.getActiveUniform(p, i).name; info.u[n] = gl.getUniformLocation(p, n);
      }
      return info;
    }

    buffer(data, target) {
      const gl = this.gl, b = gl.createBuffer();
      gl.bindBuffer(target || gl.ARRAY_BUFFER, b); gl.bufferData(target || gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
      return b;
    }

    scaleTexture(scale) {
      // the colour scale sampled into 256 texels (as Plotly does)
      const gl = this.gl, px = new Uint8Array(256 * 4);
      const stops = scale.map(([x, c]) => [x, hex(c)]);
      for (let i = 0; i < 256; i++) {
        const x = i / 255; let k = 1;
        while (k < stops.length - 1 && stops[k][0] < x) k++;
        const [x0, c0] = stops[k - 1], [x1, c1] = stops[k];
        const f = x1 > x0 ? Math.min(Math.max((x - x0) / (x1 - x0), 0), 1) : 0;
        for (let j = 0; j < 3; j++) px[4 * i + j] = Math.round(255 * (c0[j] + f * (c1[j] - c0[j])));
        px[4 * i + 3] = 255;
      }
      const t = gl.createTexture();
      gl.bindTexture(gl.TEXTURE_2D, t);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, 256, 1, 0, gl.RGBA, gl.UNSIGNED_BYTE, px);
      for (const [k, v] of [[gl.TEXTURE_MIN_FILTER, gl.LINEAR], [gl.TEXTURE_MAG_FILTER, gl.LINEAR],
        [gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE], [gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE]]) gl.texParameteri(gl.TEXTURE_2D, k, v);
      return t;
    }

    release() {
      const gl = this.gl;
      for (const o of this.objects) for (const b of o.buffers) gl.deleteBuffer(b);
      for (const o of this.objects) if (o.texture) gl.deleteTexture(o.texture);
      this.objects = [];
    }

    // --- a new frame: new buffers, the same camera ---------------------------------------
    show(frame) {
      if (!this.gl) return;
      const gl = this.gl;
      this.release();
      this.frame = frame;
      for (const m of frame.meshes) {
        const pos = decode(m.positions, Float32Array), idx = decode(m.indices, Uint32Array);
        const o = { kind: "mesh", spec: m, count: idx.length, vertices: pos.length / 3 };
        const value = m.values ? decode(m.values, Float32Array) : new Float32Array(pos.length / 3);
        o.value = m.values ? value : null;
        o.buffers = [this.buffer(pos), this.buffer(normals(pos, idx)), this.buffer(value),
          this.buffer(idx, gl.ELEMENT_ARRAY_BUFFER)];
        if (m.colorscale) o.texture = this.scaleTexture(m.colorscale);
        this.objects.push(o);
      }
      for (const s of frame.markers) {
        const pos = decode(s.positions, Float32Array), n = pos.length / 3;
        const col = new Uint8Array(4 * n), size = new Float32Array(n), sym = new Float32Array(n);
        const cols = Array.isArray(s.color) ? s.color : null;
        const one = hex(cols ? null : s.color);
        for (let i = 0; i < n; i++) {
          const c = cols ? hex(cols[i]) : one;
          col.set([255 * c[0], 255 * c[1], 255 * c[2], 255], 4 * i);
          size[i] = Array.isArray(s.size) ? s.size[i] : s.size;
          sym[i] = Array.isArray(s.symbol) ? s.symbol[i] : s.symbol;
        }
        this.objects.push({ kind: "points", spec: s, count: n, pos,
          buffers: [this.buffer(pos), this.buffer(col), this.buffer(size), this.buffer(sym)] });
      }
      const lo = frame.axes.ranges.map(r => r[0]), hi = frame.axes.ranges.map(r => r[1]);
      this.box = { lo, hi, centre: scl(add(lo, hi), 0.5), radius: 0.5 * Math.hypot(...sub(hi, lo)) };
      if (!this.camera) this.home();
      this.grid = this.gridLines();
      this.legendHTML();
      this.colorbarHTML();
      this.draw();
    }

    home() {
      const e = norm(this.frame.camera.eye);
      this.camera = { target: this.box.centre.slice(), azimuth: Math.atan2(e[1], e[0]),
        elevation: Math.asin(e[2]), distance: 2.6 * this.box.radius };
    }

    gridLines() {
      // per axis and side: the wall's quad and its grid lines (lines at the other axes' ticks)
      const { lo, hi } = this.box, ticks = this.frame.axes.ticks, walls = [];
      for (let a = 0; a < 3; a++) for (const side of [0, 1]) {
        const b = (a + 1) % 3, c = (a + 2) % 3, at = side ? hi[a] : lo[a];
        const P = (u, v) => { const q = [0, 0, 0]; q[a] = at; q[b] = u; q[c] = v; return q; };
        const quad = [P(lo[b], lo[c]), P(hi[b], lo[c]), P(hi[b], hi[c]), P(lo[b], lo[c]), P(hi[b], hi[c]), P(lo[b], hi[c])];
        const lines = [];
        for (const t of ticks[b]) lines.push(P(t, lo[c]), P(t, hi[c]));
        for (const t of ticks[c]) lines.push(P(lo[b], t), P(hi[b], t));
        walls.push({ axis: a, side, quad: this.buffer(new Float32Array(quad.flat())),
          lines: this.buffer(new Float32Array(lines.flat())), nlines: lines.length,
          color: hex(this.frame.axes.backgrounds[a]) });
      }
      for (const w of walls) this.objects.push({ kind: "wall", buffers: [w.quad, w.lines] });
      return walls;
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

    // --- the camera -------------------------------------------------------------------------
    eye() {
      const c = this.camera, ce = Math.cos(c.elevation);
      return add(c.target, scl([ce * Math.cos(c.azimuth), ce * Math.sin(c.azimuth), Math.sin(c.elevation)], c.distance));
    }

    matrices() {
      const w = this.canvas.width, h = this.canvas.height, d = this.camera.distance;
      const view = lookAt(this.eye(), this.camera.target, [0, 0, 1]);
      const proj = perspective(Math.PI / 4, w / Math.max(h, 1), d / 100, d * 10 + 4 * this.box.radius);
      return mul(proj, view);
    }

    project(mvp, p) {
      const x = mvp[0] * p[0] + mvp[4] * p[1] + mvp[8] * p[2] + mvp[12];
      const y = mvp[1] * p[0] + mvp[5] * p[1] + mvp[9] * p[2] + mvp[13];
      const w = mvp[3] * p[0] + mvp[7] * p[1] + mvp[11] * p[2] + mvp[15];
      return [(x / w + 1) / 2 * this.size.w, (1 - y / w) / 2 * this.size.h, w];
    }

    listen() {
      const cv = this.canvas;
      let drag = null, moved = false;
      cv.addEventListener("contextmenu", e => e.preventDefault());
      cv.addEventListener("pointerdown", e => {
        drag = { x: e.clientX, y: e.clientY, pan: e.button === 2 || e.shiftKey }; moved = false;
        cv.setPointerCapture(e.pointerId);
      });
      cv.addEventListener("pointermove", e => {
        if (!drag || !this.camera) { this.hover(e); return; }
        const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
        if (Math.abs(dx) + Math.abs(dy) > 2) moved = true;
        drag.x = e.clientX; drag.y = e.clientY;
        const c = this.camera;
        if (drag.pan) {
          const eye = this.eye(), f = norm(sub(c.target, eye)), r = norm(cross(f, [0, 0, 1])), u = cross(r, f);
          const k = 2 * c.distance * Math.tan(Math.PI / 8) / Math.max(this.size.h, 1);
          c.target = add(c.target, add(scl(r, -dx * k), scl(u, dy * k)));
        } else {
          c.azimuth -= dx * 0.01;
          c.elevation = Math.max(-1.55, Math.min(1.55, c.elevation + dy * 0.01));
        }
        this.draw();
      });
      cv.addEventListener("pointerup", e => {
        if (drag && !moved) this.click(e);
        drag = null;
      });
      cv.addEventListener("pointerleave", () => { this.tip.style.display = "none"; });
      cv.addEventListener("wheel", e => {
        if (!this.camera) return;
        e.preventDefault();
        this.camera.distance *= Math.exp(Math.max(-0.5, Math.min(0.5, e.deltaY * 0.001)));
        this.draw();
      }, { passive: false });
      cv.addEventListener("dblclick", () => { if (this.frame) { this.home(); this.draw(); } });
    }

    pick(e) {
      // the nearest marker within 10 px of the pointer, nearer ones first when tied
      if (!this.frame || !this.mvp) return null;
      const b = this.canvas.getBoundingClientRect(), mx = e.clientX - b.left, my = e.clientY - b.top;
      let best = null;
      for (const o of this.objects) {
        if (o.kind !== "points" || this.hidden.has(o.spec.group) || !o.spec.text) continue;
        for (let i = 0; i < o.count; i++) {
          const s = this.project(this.mvp, [o.pos[3 * i], o.pos[3 * i + 1], o.pos[3 * i + 2]]);
          if (s[2] <= 0) continue;
          const d = Math.hypot(s[0] - mx, s[1] - my);
          if (d <= 10 && (!best || d < best.d - 0.5 || (Math.abs(d - best.d) <= 0.5 && s[2] < best.w)))
            best = { d, w: s[2], o, i, x: s[0], y: s[1] };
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

    // --- drawing --------------------------------------------------------------------------
    draw() {
      if (!this.gl || !this.frame) return;
      const gl = this.gl, cv = this.canvas, r = this.el.getBoundingClientRect();
      this.size = { w: r.width, h: r.height };
      const w = Math.max(1, Math.round(r.width * this.ratio)), h = Math.max(1, Math.round(r.height * this.ratio));
      if (cv.width !== w || cv.height !== h) { cv.width = w; cv.height = h; }
      gl.viewport(0, 0, w, h);
      const bg = hex(this.frame.background);
      gl.clearColor(bg[0], bg[1], bg[2], 1);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      gl.enable(gl.DEPTH_TEST);
      const mvp = this.mvp = this.matrices(), eye = this.eye();
      this.drawWalls(mvp, eye);
      const light = norm(add(norm(sub(eye, this.camera.target)), [0.3, -0.2, 0.6]));
      const viewDir = norm(sub(eye, this.camera.target));
      const see = this.objects.filter(o => (o.kind === "mesh" || o.kind === "points") && !this.hidden.has(o.spec.group));
      for (const o of see) if (o.kind === "mesh" && o.spec.opacity >= 1) this.drawMesh(o, mvp, light, viewDir);
      for (const o of see) if (o.kind === "points") this.drawPoints(o, mvp);
      gl.enable(gl.BLEND); gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA); gl.depthMask(false);
      for (const o of see) if (o.kind === "mesh" && o.spec.opacity < 1) this.drawMesh(o, mvp, light, viewDir);
      gl.depthMask(true); gl.disable(gl.BLEND);
      this.labels(mvp);
      this.el.dispatchEvent(new CustomEvent("plant3d-drawn"));
    }

    drawWalls(mvp, eye) {
      // per axis the wall farther from the camera, with its grid lines: drawn first and
      // without depth (everything else lies inside the box, in front of them)
      const gl = this.gl, f = this.flat, { lo, hi } = this.box;
      gl.useProgram(f.p);
      gl.uniformMatrix4fv(f.u.mvp, false, mvp);
      gl.enableVertexAttribArray(f.a.p);
      gl.disable(gl.DEPTH_TEST);
      for (const w of this.grid) {
        if (w.side !== (eye[w.axis] > (lo[w.axis] + hi[w.axis]) / 2 ? 0 : 1)) continue;
        gl.bindBuffer(gl.ARRAY_BUFFER, w.quad);
        gl.vertexAttribPointer(f.a.p, 3, gl.FLOAT, false, 0, 0);
        gl.uniform4f(f.u.color, w.color[0], w.color[1], w.color[2], 1);
        gl.drawArrays(gl.TRIANGLES, 0, 6);
        gl.bindBuffer(gl.ARRAY_BUFFER, w.lines);
        gl.vertexAttribPointer(f.a.p, 3, gl.FLOAT, false, 0, 0);
        gl.uniform4f(f.u.color, 1, 1, 1, 1);
        gl.drawArrays(gl.LINES, 0, w.nlines);
      }
      gl.enable(gl.DEPTH_TEST);
      gl.disableVertexAttribArray(f.a.p);
    }

    drawMesh(o, mvp, light, viewDir) {
      const gl = this.gl, m = this.mesh, s = o.spec;
      gl.useProgram(m.p);
      gl.uniformMatrix4fv(m.u.mvp, false, mvp);
      gl.uniform3fv(m.u.light, light); gl.uniform3fv(m.u.view, viewDir);
      const L = s.lighting || { ambient: 0.8, diffuse: 0.3, specular: 0.0, roughness: 0.5 };
      gl.uniform4f(m.u.lighting, L.ambient, L.diffuse, L.specular, L.roughness);
      gl.uniform1f(m.u.opacity, s.opacity);
      const c = hex(s.color); gl.uniform3f(m.u.color, c[0], c[1], c[2]);
      gl.uniform1f(m.u.useScale, o.texture ? 1 : 0);
      if (o.texture) {
        gl.activeTexture(gl.TEXTURE0); gl.bindTexture(gl.TEXTURE_2D, o.texture); gl.uniform1i(m.u.scale, 0);
        gl.uniform2f(m.u.range, s.cmin, s.cmax);
      }
      const [bp, bn, bv, bi] = o.buffers;
      for (const [loc, buf, k] of [[m.a.p, bp, 3], [m.a.n, bn, 3], [m.a.v, bv, 1]]) {
        gl.bindBuffer(gl.ARRAY_BUFFER, buf); gl.enableVertexAttribArray(loc); gl.vertexAttribPointer(loc, k, gl.FLOAT, false, 0, 0);
      }
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, bi);
      gl.drawElements(gl.TRIANGLES, o.count, gl.UNSIGNED_INT, 0);
      for (const loc of [m.a.p, m.a.n, m.a.v]) gl.disableVertexAttribArray(loc);
    }

    drawPoints(o, mvp) {
      const gl = this.gl, q = this.points, s = o.spec;
      gl.useProgram(q.p);
      gl.uniformMatrix4fv(q.u.mvp, false, mvp);
      gl.uniform1f(q.u.ratio, this.ratio);
      const lc = hex(s.line ? s.line.color : "#333333");
      gl.uniform4f(q.u.line, lc[0], lc[1], lc[2], s.line ? s.line.width : 0);
      const [bp, bc, bs, bk] = o.buffers;
      gl.bindBuffer(gl.ARRAY_BUFFER, bp); gl.enableVertexAttribArray(q.a.p); gl.vertexAttribPointer(q.a.p, 3, gl.FLOAT, false, 0, 0);
      gl.bindBuffer(gl.ARRAY_BUFFER, bc); gl.enableVertexAttribArray(q.a.c); gl.vertexAttribPointer(q.a.c, 4, gl.UNSIGNED_BYTE, true, 0, 0);
      gl.bindBuffer(gl.ARRAY_BUFFER, bs); gl.enableVertexAttribArray(q.a.s); gl.vertexAttribPointer(q.a.s, 1, gl.FLOAT, false, 0, 0);
      gl.bindBuffer(gl.ARRAY_BUFFER, bk); gl.enableVertexAttribArray(q.a.k); gl.vertexAttribPointer(q.a.k, 1, gl.FLOAT, false, 0, 0);
      gl.drawArrays(gl.POINTS, 0, o.count);
      for (const loc of [q.a.p, q.a.c, q.a.s, q.a.k]) gl.disableVertexAttribArray(loc);
    }

    labels(mvp) {
      // the frame's labels, the axes' tick labels and titles as HTML at their projected points
      const out = [], { lo, hi } = this.box, eye = this.eye(), ax = this.frame.axes;
      const place = (p, text, cls, style) => {
        const s = this.project(mvp, p);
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
      return {
        names: this.objects.filter(o => o.spec).map(o => o.spec.name),
        drawn: this.objects.filter(o => o.spec && !this.hidden.has(o.spec.group)).map(o => o.spec.name),
        types: this.objects.filter(o => o.spec).map(o => o.kind),
        ids: nodes ? nodes.spec.customdata.slice() : [],
        x: xyz(0), y: xyz(1), z: xyz(2),
        vertices: tubes ? tubes.vertices : 0,
        intensity: tubes && tubes.value ? Array.from(tubes.value) : [],
        transparent: this.objects.filter(o => o.kind === "mesh" && o.spec.opacity < 1).map(o => o.spec.name),
        labels: Array.from(this.overlay.querySelectorAll(".annotation-scene")).map(e => e.textContent),
        legend: f.legend.map(l => l.name),
        ratio: this.ratio, screen: window.devicePixelRatio, key: f.key,
      };
    }
  }

  function view(id) {
    const el = document.getElementById(id);
    if (!el) return null;
    if (!el.__plant3d) el.__plant3d = new View(el);
    return el.__plant3d;
  }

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
})();
