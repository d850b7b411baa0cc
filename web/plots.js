// Line plots on Canvas 2D: axes with ticks, a legend, an optional log
// scale and an optional vertical cursor (the time being shown).

// About five round tick values covering [lo, hi].
function ticks(lo, hi) {
  const span = hi - lo || Math.abs(hi) || 1;
  const raw = span / 5;
  const power = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * power).find((s) => s >= raw) ?? raw;
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) out.push(Math.abs(v) < step * 1e-9 ? 0 : v);
  return out;
}

function label(v) {
  if (v === 0) return '0';
  const a = Math.abs(v);
  if (a >= 1e4 || a < 1e-3) return v.toExponential(0);
  return String(Number(v.toPrecision(3)));
}

// Draws series [{name, color, xs, ys, dash}] on canvas; options: title,
// xLabel, yLabel, log (base-10 y axis: non-positive values are left out),
// cursor (an x to mark).
export function plot(canvas, series, options) {
  const ratio = window.devicePixelRatio || 1;
  const width = canvas.clientWidth || 400;
  const height = canvas.clientHeight || 220;
  if (canvas.width !== Math.round(width * ratio)) canvas.width = Math.round(width * ratio);
  if (canvas.height !== Math.round(height * ratio)) canvas.height = Math.round(height * ratio);
  const g = canvas.getContext('2d');
  g.setTransform(ratio, 0, 0, ratio, 0, 0);
  g.fillStyle = '#ffffff';
  g.fillRect(0, 0, width, height);
  const toY = options.log ? (y) => (y > 0 && Number.isFinite(y) ? Math.log10(y) : null) : (y) => (Number.isFinite(y) ? y : null);
  const shown = series.map((s) => ({ ...s, vs: s.ys.map(toY) }));
  let xlo = Infinity;
  let xhi = -Infinity;
  let ylo = Infinity;
  let yhi = -Infinity;
  for (const s of shown) {
    s.xs.forEach((x, i) => {
      if (s.vs[i] === null) return;
      xlo = Math.min(xlo, x);
      xhi = Math.max(xhi, x);
      ylo = Math.min(ylo, s.vs[i]);
      yhi = Math.max(yhi, s.vs[i]);
    });
  }
  const left = 58;
  const right = 12;
  const top = 24;
  const bottom = 34;
  g.fillStyle = '#222';
  g.font = '13px system-ui, sans-serif';
  g.fillText(options.title, left, 16);
  if (!Number.isFinite(xlo)) {
    g.fillStyle = '#777';
    g.fillText('no data', left, top + 30);
    return;
  }
  if (xhi === xlo) xhi = xlo + 1;
  if (options.log) {
    ylo = Math.floor(ylo);
    yhi = Math.max(Math.ceil(yhi), ylo + 1);
  } else {
    if (ylo > 0 && ylo < 0.5 * yhi) ylo = 0;
    if (yhi === ylo) yhi = ylo + (Math.abs(ylo) || 1);
  }
  const px = (x) => left + ((x - xlo) / (xhi - xlo)) * (width - left - right);
  const py = (v) => height - bottom - ((v - ylo) / (yhi - ylo)) * (height - top - bottom);
  g.strokeStyle = '#999';
  g.lineWidth = 1;
  g.strokeRect(left, top, width - left - right, height - top - bottom);
  g.font = '11px system-ui, sans-serif';
  g.fillStyle = '#444';
  g.textAlign = 'center';
  for (const x of ticks(xlo, xhi)) {
    g.fillText(label(x), px(x), height - bottom + 14);
  }
  g.fillText(options.xLabel, left + (width - left - right) / 2, height - 4);
  g.textAlign = 'right';
  const yticks = options.log
    ? Array.from({ length: yhi - ylo + 1 }, (_, i) => ylo + i).filter((_, i, all) => all.length <= 8 || i % Math.ceil(all.length / 8) === 0)
    : ticks(ylo, yhi);
  for (const v of yticks) {
    g.fillText(options.log ? `1e${v}` : label(v), left - 4, py(v) + 4);
    g.strokeStyle = '#eee';
    g.beginPath();
    g.moveTo(left + 1, py(v));
    g.lineTo(width - right - 1, py(v));
    g.stroke();
  }
  g.textAlign = 'left';
  for (const s of shown) {
    g.strokeStyle = s.color;
    g.lineWidth = 1.6;
    g.setLineDash(s.dash ?? []);
    g.beginPath();
    let open = false;
    s.xs.forEach((x, i) => {
      const v = s.vs[i];
      if (v === null) {
        open = false;
        return;
      }
      if (open) g.lineTo(px(x), py(v));
      else g.moveTo(px(x), py(v));
      open = true;
    });
    g.stroke();
    if (s.marks) {
      g.fillStyle = s.color;
      s.xs.forEach((x, i) => {
        if (s.vs[i] !== null) g.fillRect(px(x) - 2, py(s.vs[i]) - 2, 4, 4);
      });
    }
  }
  g.setLineDash([]);
  if (options.cursor !== undefined && options.cursor >= xlo && options.cursor <= xhi) {
    g.strokeStyle = 'rgba(31, 95, 191, 0.5)';
    g.beginPath();
    g.moveTo(px(options.cursor), top);
    g.lineTo(px(options.cursor), height - bottom);
    g.stroke();
  }
  // The legend, top right, one line per series.
  g.font = '11px system-ui, sans-serif';
  shown.forEach((s, i) => {
    const y = top + 14 + 14 * i;
    const w = g.measureText(s.name).width;
    const x = width - right - w - 26;
    g.fillStyle = 'rgba(255, 255, 255, 0.85)';
    g.fillRect(x - 4, y - 10, w + 30, 14);
    g.fillStyle = s.color;
    g.fillRect(x, y - 5, 16, 3);
    g.fillStyle = '#222';
    g.fillText(s.name, x + 20, y);
  });
}
