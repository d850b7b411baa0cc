// The 3D view, drawn with Canvas 2D: a perspective camera orbiting a target
// (z up, the job's own frame), moved by pointer events (mouse, pen and
// touch alike), and the motions drawn as bodies, ghosts and paths.

const TAU = 2 * Math.PI;

function sub(a, b) {
  return [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
}

function dot(a, b) {
  return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

function unit(v) {
  const n = Math.hypot(v[0], v[1], v[2]) || 1;
  return [v[0] / n, v[1] / n, v[2] / n];
}

function cross(a, b) {
  return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
}

export class View3D {
  constructor(canvas, onChange) {
    this.canvas = canvas;
    this.context = canvas.getContext('2d');
    this.onChange = onChange;
    this.target = [0, 0, 0];
    this.distance = 10;
    this.yaw = -0.9;
    this.pitch = 0.5;
    // Each entry: {motion, color, primary}.
    this.motions = [];
    this.show = { ghosts: true, paths: true };
    this.pointers = new Map();
    this.listen();
  }

  // Sets the motions drawn (the first is the primary one) and frames them.
  setMotions(motions) {
    this.motions = motions;
    this.fit();
  }

  // Centres the camera on everything drawn and backs off until it fits.
  fit() {
    const points = [];
    for (const { motion } of this.motions) {
      const paths = motion.paths();
      points.push(...paths.barycenter, ...paths.point);
      for (const key of motion.scene.keys) points.push(...motion.pointsAt(key));
    }
    if (points.length === 0) return;
    const lo = [Infinity, Infinity, Infinity];
    const hi = [-Infinity, -Infinity, -Infinity];
    for (const p of points) {
      for (let k = 0; k < 3; k++) {
        lo[k] = Math.min(lo[k], p[k]);
        hi[k] = Math.max(hi[k], p[k]);
      }
    }
    this.target = [0, 1, 2].map((k) => (lo[k] + hi[k]) / 2);
    const radius = Math.max(0.5 * Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]), 1e-3);
    this.distance = 2.6 * radius;
  }

  camera() {
    const c = Math.cos(this.pitch);
    const eye = [
      this.target[0] + this.distance * c * Math.cos(this.yaw),
      this.target[1] + this.distance * c * Math.sin(this.yaw),
      this.target[2] + this.distance * Math.sin(this.pitch),
    ];
    const forward = unit(sub(this.target, eye));
    const right = unit(cross(forward, [0, 0, 1]));
    const up = cross(right, forward);
    return { eye, forward, right, up };
  }

  // Screen coordinates (CSS pixels) and depth of world point p; null behind the eye.
  project(camera, p) {
    const d = sub(p, camera.eye);
    const z = dot(d, camera.forward);
    if (z <= 1e-6 * this.distance) return null;
    const focal = 1.2 * Math.min(this.width, this.height);
    return {
      x: this.width / 2 + (focal * dot(d, camera.right)) / z,
      y: this.height / 2 - (focal * dot(d, camera.up)) / z,
      z,
    };
  }

  // Draws every motion at time t; returns what was drawn of the primary
  // motion: its pose and its feature points' world positions.
  render(t) {
    this.resize();
    const g = this.context;
    g.setTransform(this.ratio, 0, 0, this.ratio, 0, 0);
    g.fillStyle = '#fbfbfd';
    g.fillRect(0, 0, this.width, this.height);
    const camera = this.camera();
    this.drawGround(camera);
    let drawn = null;
    // Alone, the barycenter path has a color of its own; compared, each
    // motion's path takes its body's color. The primary motion is drawn last,
    // on top.
    const alone = this.motions.length === 1;
    const order = [...this.motions].sort((a, b) => Number(a.primary) - Number(b.primary));
    order.forEach(({ motion, color, primary }) => {
      if (this.show.paths) {
        const paths = motion.paths();
        this.polyline(camera, paths.barycenter, alone ? '#c8551f' : color, primary ? 2 : 1.5, []);
        if (primary) this.polyline(camera, paths.point, '#2b8a3e', 1.5, [5, 4]);
      }
      if (this.show.ghosts && primary) {
        for (const key of motion.scene.keys) {
          this.body(camera, motion, motion.pointsAt(key), color, 0.28, false);
        }
      }
      const pose = motion.poseAt(motion.wrap(t));
      const points = motion.pointsAt(pose);
      this.body(camera, motion, points, color, 1, primary);
      if (primary) drawn = { ...pose, points };
    });
    return drawn;
  }

  resize() {
    const ratio = window.devicePixelRatio || 1;
    const width = this.canvas.clientWidth || 640;
    const height = this.canvas.clientHeight || 480;
    if (this.canvas.width !== Math.round(width * ratio) || this.canvas.height !== Math.round(height * ratio)) {
      this.canvas.width = Math.round(width * ratio);
      this.canvas.height = Math.round(height * ratio);
    }
    this.ratio = ratio;
    this.width = width;
    this.height = height;
  }

  // A square grid under the scene at the lowest key's height, for depth cues.
  drawGround(camera) {
    const g = this.context;
    const size = this.distance / 2.6;
    const step = 10 ** Math.floor(Math.log10(size / 2));
    const n = Math.ceil(size / step);
    const cx = Math.round(this.target[0] / step) * step;
    const cy = Math.round(this.target[1] / step) * step;
    const z = this.groundHeight();
    g.lineWidth = 1;
    g.strokeStyle = '#e3e5ea';
    for (let i = -n; i <= n; i++) {
      this.segment(camera, [cx + i * step, cy - n * step, z], [cx + i * step, cy + n * step, z]);
      this.segment(camera, [cx - n * step, cy + i * step, z], [cx + n * step, cy + i * step, z]);
    }
  }

  groundHeight() {
    let z = Infinity;
    for (const { motion } of this.motions) {
      for (const p of motion.paths().barycenter) z = Math.min(z, p[2]);
    }
    return Number.isFinite(z) ? z - this.distance / 10 : this.target[2];
  }

  segment(camera, a, b) {
    const pa = this.project(camera, a);
    const pb = this.project(camera, b);
    if (!pa || !pb) return;
    const g = this.context;
    g.beginPath();
    g.moveTo(pa.x, pa.y);
    g.lineTo(pb.x, pb.y);
    g.stroke();
  }

  polyline(camera, points, color, width, dash) {
    const g = this.context;
    g.strokeStyle = color;
    g.lineWidth = width;
    g.setLineDash(dash);
    g.beginPath();
    let open = false;
    for (const p of points) {
      const s = this.project(camera, p);
      if (!s) {
        open = false;
        continue;
      }
      if (open) g.lineTo(s.x, s.y);
      else g.moveTo(s.x, s.y);
      open = true;
    }
    g.stroke();
    g.setLineDash([]);
  }

  // The body's skeleton and points; the plot point ringed on the primary body.
  body(camera, motion, points, color, alpha, primary) {
    const g = this.context;
    const screen = points.map((p) => this.project(camera, p));
    g.globalAlpha = alpha;
    g.strokeStyle = color;
    g.lineWidth = primary ? 2 : 1.5;
    for (const [i, j] of motion.edges) {
      if (!screen[i] || !screen[j]) continue;
      g.beginPath();
      g.moveTo(screen[i].x, screen[i].y);
      g.lineTo(screen[j].x, screen[j].y);
      g.stroke();
    }
    g.fillStyle = color;
    screen.forEach((s, i) => {
      if (!s) return;
      g.beginPath();
      g.arc(s.x, s.y, primary ? 4 : 3, 0, TAU);
      g.fill();
      if (primary && i === motion.scene.plot_point) {
        g.strokeStyle = '#2b8a3e';
        g.beginPath();
        g.arc(s.x, s.y, 7, 0, TAU);
        g.stroke();
        g.strokeStyle = color;
      }
    });
    g.globalAlpha = 1;
  }

  // Orbit (drag), pan (right or middle drag, or shift-drag; two fingers),
  // zoom (wheel; pinch).
  listen() {
    const c = this.canvas;
    c.addEventListener('contextmenu', (e) => e.preventDefault());
    c.addEventListener('pointerdown', (e) => {
      c.setPointerCapture(e.pointerId);
      this.pointers.set(e.pointerId, { x: e.clientX, y: e.clientY });
      this.panning = e.button === 1 || e.button === 2 || e.shiftKey;
    });
    const lift = (e) => this.pointers.delete(e.pointerId);
    c.addEventListener('pointerup', lift);
    c.addEventListener('pointercancel', lift);
    c.addEventListener('pointermove', (e) => {
      const last = this.pointers.get(e.pointerId);
      if (!last) return;
      const before = [...this.pointers.values()].map((p) => ({ ...p }));
      this.pointers.set(e.pointerId, { x: e.clientX, y: e.clientY });
      const after = [...this.pointers.values()];
      if (after.length === 1) {
        const dx = e.clientX - last.x;
        const dy = e.clientY - last.y;
        if (this.panning) this.pan(dx, dy);
        else this.orbit(dx, dy);
      } else if (after.length === 2) {
        const spread = (ps) => Math.hypot(ps[0].x - ps[1].x, ps[0].y - ps[1].y);
        const middle = (ps) => ({ x: (ps[0].x + ps[1].x) / 2, y: (ps[0].y + ps[1].y) / 2 });
        const ratio = spread(before) / Math.max(spread(after), 1);
        this.zoom(ratio);
        const m0 = middle(before);
        const m1 = middle(after);
        this.pan(m1.x - m0.x, m1.y - m0.y);
      }
      this.onChange();
    });
    c.addEventListener(
      'wheel',
      (e) => {
        e.preventDefault();
        this.zoom(Math.exp(e.deltaY * 0.0015));
        this.onChange();
      },
      { passive: false },
    );
  }

  orbit(dx, dy) {
    this.yaw -= dx * 0.008;
    this.pitch = Math.max(-1.5, Math.min(1.5, this.pitch + dy * 0.008));
  }

  pan(dx, dy) {
    const { right, up } = this.camera();
    const scale = this.distance / (1.2 * Math.min(this.width || 640, this.height || 480));
    for (let k = 0; k < 3; k++) this.target[k] += scale * (-dx * right[k] + dy * up[k]);
  }

  zoom(factor) {
    this.distance = Math.max(1e-3, Math.min(1e6, this.distance * factor));
  }
}
