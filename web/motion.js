// A solved motion as the viewer reads it: the result document's samples,
// the job's body (its scene), and what follows from them: the pose at any
// time, the feature points' world positions, speeds and the energy density.

// Rotates v by the unit quaternion q = {w, x, y, z}.
export function rotate(q, v) {
  const { w, x, y, z } = q;
  // v + 2 w (u x v) + 2 u x (u x v), u the vector part.
  const cx = y * v[2] - z * v[1];
  const cy = z * v[0] - x * v[2];
  const cz = x * v[1] - y * v[0];
  return [
    v[0] + 2 * (w * cx + y * cz - z * cy),
    v[1] + 2 * (w * cy + z * cx - x * cz),
    v[2] + 2 * (w * cz + x * cy - y * cx),
  ];
}

export function cross(a, b) {
  return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
}

export function norm(v) {
  return Math.hypot(v[0], v[1], v[2]);
}

function add(a, b) {
  return [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
}

// Spherical linear interpolation between unit quaternions, the short way.
function slerp(a, b, s) {
  let dot = a.w * b.w + a.x * b.x + a.y * b.y + a.z * b.z;
  let sign = 1;
  if (dot < 0) {
    dot = -dot;
    sign = -1;
  }
  let wa = 1 - s;
  let wb = s;
  // Nearly equal rotations: the linear blend is exact to rounding.
  if (dot < 1 - 1e-12) {
    const angle = Math.acos(Math.min(dot, 1));
    const sin = Math.sin(angle);
    wa = Math.sin((1 - s) * angle) / sin;
    wb = Math.sin(s * angle) / sin;
  }
  wb *= sign;
  const q = {
    w: wa * a.w + wb * b.w,
    x: wa * a.x + wb * b.x,
    y: wa * a.y + wb * b.y,
    z: wa * a.z + wb * b.z,
  };
  const n = Math.hypot(q.w, q.x, q.y, q.z);
  return { w: q.w / n, x: q.x / n, y: q.y / n, z: q.z / n };
}

// Where body point p is at pose {rotation, translation}.
export function place(pose, p) {
  return add(rotate(pose.rotation, p), pose.translation);
}

// The edges drawn between the feature points: every pair for a small body,
// else each point to its two nearest (a skeleton, not a hull, so that a body
// of a few points stays readable from any side).
export function skeleton(points) {
  const edges = [];
  const n = points.length;
  if (n <= 8) {
    for (let i = 0; i < n; i++) for (let j = i + 1; j < n; j++) edges.push([i, j]);
    return edges;
  }
  const seen = new Set();
  for (let i = 0; i < n; i++) {
    const near = points
      .map((p, j) => [j, norm([p[0] - points[i][0], p[1] - points[i][1], p[2] - points[i][2]])])
      .filter(([j]) => j !== i)
      .sort((a, b) => a[1] - b[1])
      .slice(0, 2);
    for (const [j] of near) {
      const key = i < j ? `${i}-${j}` : `${j}-${i}`;
      if (!seen.has(key)) {
        seen.add(key);
        edges.push([Math.min(i, j), Math.max(i, j)]);
      }
    }
  }
  return edges;
}

export class Motion {
  // result: the result document; scene: GET /v1/jobs/{id}/scene.
  constructor(result, scene) {
    if (!Array.isArray(result.samples) || result.samples.length === 0) {
      throw new Error('the result has no samples');
    }
    this.result = result;
    this.scene = scene;
    this.samples = result.samples;
    this.times = this.samples.map((s) => s.time);
    this.start = this.times[0];
    this.end = this.times[this.times.length - 1];
    this.closed = scene.closed;
    this.edges = skeleton(scene.points);
  }

  get duration() {
    return this.end - this.start;
  }

  // The time drawn for playback time t: t itself within the sampled span;
  // beyond it a closed motion repeats with its period, an open one rests
  // at its nearer end.
  wrap(t) {
    if (t >= this.start && t <= this.end) return t;
    const period = this.scene.period;
    if (this.closed && period > 0) {
      let u = (t - this.start) % period;
      if (u < 0) u += period;
      return this.start + u;
    }
    return Math.min(Math.max(t, this.start), this.end);
  }

  // The index i with times[i] <= t < times[i + 1] (t within the samples).
  interval(t) {
    let lo = 0;
    let hi = this.times.length - 1;
    while (hi - lo > 1) {
      const mid = (lo + hi) >> 1;
      if (this.times[mid] <= t) lo = mid;
      else hi = mid;
    }
    return lo;
  }

  // The pose at time t (clamped to the sampled span). At a sample time it is
  // that sample's pose exactly; between samples the translation is the cubic
  // Hermite curve of the two samples' positions and velocities, and the
  // rotation their slerp (the samples are dense: a plot of 101 or more).
  poseAt(t) {
    const s = this.samples;
    if (s.length === 1 || t <= this.start) return pose(s[0]);
    if (t >= this.end) return pose(s[s.length - 1]);
    const i = this.interval(t);
    const a = s[i];
    const b = s[i + 1];
    if (t === a.time) return pose(a);
    const h = b.time - a.time;
    const u = (t - a.time) / h;
    const h00 = (1 + 2 * u) * (1 - u) * (1 - u);
    const h10 = u * (1 - u) * (1 - u);
    const h01 = u * u * (3 - 2 * u);
    const h11 = u * u * (u - 1);
    const translation = [0, 1, 2].map(
      (k) =>
        h00 * a.translation[k] +
        h10 * h * a.velocity[k] +
        h01 * b.translation[k] +
        h11 * h * b.velocity[k],
    );
    return { time: t, rotation: slerp(a.rotation, b.rotation, u), translation };
  }

  // The feature points' world positions at a pose.
  pointsAt(p) {
    return this.scene.points.map((x) => place(p, x));
  }

  barycenterAt(p) {
    return place(p, this.scene.barycenter);
  }

  // The barycenter's path and one feature point's, at the sample times.
  paths(point = this.scene.plot_point) {
    const body = this.scene.points[point] ?? this.scene.barycenter;
    return {
      barycenter: this.samples.map((s) => place(pose(s), this.scene.barycenter)),
      point: this.samples.map((s) => place(pose(s), body)),
    };
  }

  // Per sample: the barycenter's speed and the angular speed.
  speeds() {
    const c = this.scene.barycenter;
    return this.samples.map((s) => {
      const r = rotate(s.rotation, c);
      return {
        time: s.time,
        speed: norm(add(s.velocity, cross(s.angular_velocity, r))),
        angular: norm(s.angular_velocity),
      };
    });
  }

  // Per sample, the integrands of E1 and E2: sum_i w_i |x_i'|^2 and
  // sum_i w_i |x_i''|^2 over the feature points, from the sample's velocity,
  // angular velocity and accelerations (x' = v + w x r,
  // x'' = a + alpha x r + w x (w x r), r = R x0). Their integrals over the
  // samples' span are E1 and E2 of the continuous motion.
  density() {
    const { points, weights } = this.scene;
    return this.samples.map((s) => {
      let e1 = 0;
      let e2 = 0;
      points.forEach((x0, i) => {
        const r = rotate(s.rotation, x0);
        const wr = cross(s.angular_velocity, r);
        const v = add(s.velocity, wr);
        const a = add(add(s.acceleration, cross(s.angular_acceleration, r)), cross(s.angular_velocity, wr));
        e1 += weights[i] * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
        e2 += weights[i] * (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
      });
      return { time: s.time, e1, e2 };
    });
  }
}

// The trapezoidal integral of ys over xs.
export function integral(xs, ys) {
  let total = 0;
  for (let i = 1; i < xs.length; i++) total += 0.5 * (xs[i] - xs[i - 1]) * (ys[i] + ys[i - 1]);
  return total;
}

function pose(sample) {
  return {
    time: sample.time,
    rotation: { ...sample.rotation },
    translation: [...sample.translation],
  };
}
