// The viewer page: the job editor, the job's progress, the 3D view, the
// plots and the comparison table, wired together. The page's state is on
// <body data-state>: loading, solving, ready, or error (with data-error).

import * as api from './api.js';
import { Motion, integral } from './motion.js';
import { plot } from './plots.js';
import { View3D } from './view3d.js';

const $ = (id) => document.getElementById(id);

const ui = {
  example: $('example'),
  loadExample: $('load-example'),
  text: $('job-text'),
  submit: $('submit'),
  cancel: $('cancel'),
  token: $('token'),
  progress: $('progress'),
  error: $('error'),
  errorList: $('error-list'),
  errorTitle: $('error-title'),
  status: $('status'),
  canvas: $('scene'),
  play: $('play'),
  scrub: $('scrub'),
  time: $('time'),
  speed: $('speed'),
  loop: $('loop'),
  ghosts: $('show-ghosts'),
  paths: $('show-paths'),
  downloads: $('downloads'),
  permalink: $('permalink'),
  speedPlot: $('plot-speed'),
  densityPlot: $('plot-density'),
  convergencePlot: $('plot-convergence'),
  compareTrio: $('compare-trio'),
  compareId: $('compare-id'),
  compareAdd: $('compare-add'),
  energies: $('energies-body'),
};

// The colors of the compared motions, the primary one first.
const COLORS = ['#1f5fbf', '#b8327a', '#7a5a00', '#0f8a8a', '#6a3fb5', '#444444'];

const view = new View3D(ui.canvas, () => render());

const state = {
  // Each loaded job: {id, name, motion, color}; the first is the primary.
  entries: [],
  // The job being solved or shown, and what its polls reported.
  following: null,
  live: [],
  time: 0,
  playing: false,
  lastFrame: null,
  drawn: null,
  // Whether the examples were read (a server with a token refuses until given it).
  started: false,
};

function setState(name, error) {
  document.body.dataset.state = name;
  if (error) document.body.dataset.error = error;
  else delete document.body.dataset.error;
}

function say(text) {
  ui.status.textContent = text;
}

// ------------------------------------------------------------ errors

// The [start, end) of the value at JSON pointer `pointer` in `text`, or of
// the deepest member on its way that exists (a missing member's parent);
// null when the text is not JSON.
export function locate(text, pointer) {
  const want =
    pointer === ''
      ? []
      : pointer
          .split('/')
          .slice(1)
          .map((s) => s.replace(/~1/g, '/').replace(/~0/g, '~'));
  let i = 0;
  let best = null;
  const space = () => {
    while (i < text.length && ' \t\r\n'.includes(text[i])) i++;
  };
  const string = () => {
    const start = i++;
    while (i < text.length && text[i] !== '"') i += text[i] === '\\' ? 2 : 1;
    i++;
    return JSON.parse(text.slice(start, i));
  };
  const expect = (c) => {
    space();
    if (text[i] !== c) throw new Error(`expected ${c}`);
    i++;
  };
  // Reads one value; `onPath` while the pointer runs through it.
  const value = (depth, onPath) => {
    space();
    const start = i;
    const child = (name) => onPath && depth < want.length && want[depth] === name;
    if (text[i] === '{') {
      i++;
      space();
      if (text[i] === '}') i++;
      else {
        for (;;) {
          space();
          const key = string();
          expect(':');
          value(depth + 1, child(key));
          space();
          if (text[i] === ',') i++;
          else {
            expect('}');
            break;
          }
        }
      }
    } else if (text[i] === '[') {
      i++;
      space();
      if (text[i] === ']') i++;
      else {
        for (let index = 0; ; index++) {
          value(depth + 1, child(String(index)));
          space();
          if (text[i] === ',') i++;
          else {
            expect(']');
            break;
          }
        }
      }
    } else if (text[i] === '"') {
      string();
    } else {
      const literal = /^(-?[0-9][0-9.eE+-]*|true|false|null)/.exec(text.slice(i, i + 400));
      if (!literal) throw new Error('not JSON');
      i += literal[0].length;
    }
    if (onPath && (best === null || depth >= best.depth)) best = { depth, start, end: i };
  };
  try {
    value(0, true);
  } catch {
    return null;
  }
  return best && [best.start, best.end];
}

// Selects the editor's text at `pointer`.
function showPointer(pointer) {
  const range = locate(ui.text.value, pointer);
  ui.text.focus();
  if (range) {
    ui.text.setSelectionRange(range[0], range[1]);
    // Scroll the selection into view: the line's share of the text's height.
    const line = ui.text.value.slice(0, range[0]).split('\n').length - 1;
    const lines = ui.text.value.split('\n').length;
    ui.text.scrollTop = (line / lines) * ui.text.scrollHeight - ui.text.clientHeight / 3;
  }
}

// Shows a failure: a problem's field errors by pointer, each a button that
// selects its place in the editor.
function showError(error) {
  const problem = error instanceof api.Problem ? error : null;
  const title = problem ? problem.document.title || 'Error' : 'Error';
  const detail =
    problem && problem.status === 401
      ? 'this server needs an API token: enter it above'
      : error.message || String(error);
  ui.errorTitle.textContent = `${title}: ${detail}`;
  ui.errorList.replaceChildren(
    ...(problem ? problem.errors : []).map((field) => {
      const item = document.createElement('li');
      const button = document.createElement('button');
      button.type = 'button';
      button.className = 'pointer';
      button.textContent = field.pointer === '' ? '(the document)' : field.pointer;
      button.dataset.pointer = field.pointer;
      button.setAttribute('aria-label', `show ${field.pointer || 'the document'} in the editor`);
      button.addEventListener('click', () => showPointer(field.pointer));
      item.append(button, ` ${field.message}`);
      return item;
    }),
  );
  ui.error.hidden = false;
  const pointers = problem ? problem.errors.map((e) => e.pointer).join(' ') : '';
  setState('error', pointers ? `${detail} (${pointers})` : detail);
  say('');
}

function clearError() {
  ui.error.hidden = true;
  ui.errorList.replaceChildren();
}

// ------------------------------------------------------------ jobs

const sleep = (ms) => new Promise((done) => setTimeout(done, ms));

function format(x) {
  return Number.isFinite(x) ? x.toExponential(4) : String(x);
}

// A running job's last report: its phase and grid (`setup` has no
// objective yet), and there the iteration, objective and gradient norm.
function showProgress(status, p) {
  const where = p.phase ? `${p.phase} on ${p.grid_nodes} nodes, ` : '';
  const numbers =
    p.objective === undefined
      ? ''
      : `, objective ${format(p.objective)}, gradient norm ${format(p.gradient_norm)}`;
  ui.progress.textContent = `${status}: ${where}iteration ${p.iteration}${numbers}`;
  if (p.objective === undefined) return;
  // The live plot follows one grid: a new grid's iterations start again.
  const last = state.live[state.live.length - 1];
  if (last && last.grid_nodes !== p.grid_nodes) state.live = [];
  if (!last || last.iteration !== p.iteration || last.grid_nodes !== p.grid_nodes) {
    state.live.push(p);
    drawConvergence();
  }
}

// Polls job `id` until it finishes; shows its progress on the way.
async function follow(id, { live = true } = {}) {
  let pause = 100;
  for (;;) {
    const job = await api.job(id);
    if (job.status === 'queued' || job.status === 'running') {
      if (document.body.dataset.state === 'loading') setState('solving');
      if (live && job.progress) {
        showProgress(job.status, job.progress);
      } else if (live) {
        ui.progress.textContent = `${job.status}…`;
      }
      await sleep(pause);
      pause = Math.min(pause * 1.5, 500);
      continue;
    }
    return job;
  }
}

// The problem of a failed job, as its view reports it.
function failure(job) {
  const problem = job.error ?? { title: 'Failed', detail: 'the job failed' };
  return new api.Problem(problem, problem.status ?? 422);
}

// Loads a finished job's motion; throws its problem when it has none.
async function load(id, name, live = false) {
  const job = await follow(id, { live });
  if (job.status === 'failed') throw failure(job);
  const [result, scene] = await Promise.all([api.result(id), api.scene(id)]);
  return { id, name: name ?? id.slice(0, 8), status: job.status, motion: new Motion(result, scene) };
}

// Shows the loaded entries, the first as the primary motion.
function show(entries) {
  state.entries = entries.map((entry, i) => ({ ...entry, color: COLORS[i % COLORS.length] }));
  const primary = state.entries[0];
  view.setMotions(state.entries.map((e, i) => ({ motion: e.motion, color: e.color, primary: i === 0 })));
  const m = primary.motion;
  ui.scrub.min = String(m.start);
  ui.scrub.max = String(m.end);
  ui.scrub.step = String(m.duration / 1000 || 1);
  ui.loop.checked = m.closed;
  state.live = [];
  setTime(m.start);
  fillTable();
  offerDownloads(primary);
  drawPlots();
  const closed = m.closed ? `closed, period ${m.scene.period}` : 'open';
  say(`job ${primary.id}: ${primary.status}, ${m.samples.length} samples, ${closed}`);
  setState('ready');
}

async function openJobs(ids) {
  setState('loading');
  say('loading…');
  try {
    show(await Promise.all(ids.map((id, i) => load(id, undefined, i === 0))));
  } catch (error) {
    showError(error);
  }
}

async function submitEditor() {
  clearError();
  const text = ui.text.value;
  try {
    JSON.parse(text);
  } catch (error) {
    showError(new Error(`the job is not JSON: ${error.message}`));
    return;
  }
  setState('solving');
  state.live = [];
  drawConvergence();
  try {
    const queued = await api.submit(text);
    state.following = queued.id;
    ui.cancel.disabled = false;
    history.replaceState(null, '', `?job=${encodeURIComponent(queued.id)}`);
    const finished = await follow(queued.id);
    ui.cancel.disabled = true;
    if (finished.status === 'failed') throw failure(finished);
    ui.progress.textContent = `${finished.status}`;
    show([await load(queued.id)]);
  } catch (error) {
    ui.cancel.disabled = true;
    showError(error);
  }
}

async function cancelFollowed() {
  if (!state.following) return;
  try {
    const job = await api.cancel(state.following);
    ui.progress.textContent = `cancel asked: ${job.status}`;
  } catch (error) {
    showError(error);
  }
}

// Solves Fig. 1's three motions (E1, E2 + 0.05 E1, E2) and compares them.
async function compareTrio() {
  clearError();
  setState('solving');
  say('solving fig1-e1, fig1-tension and fig1-e2…');
  try {
    const names = ['fig1-e1', 'fig1-tension', 'fig1-e2'];
    const entries = await Promise.all(
      names.map(async (name) => {
        const queued = await api.submit(await api.example(name));
        return load(queued.id, name);
      }),
    );
    history.replaceState(null, '', `?${entries.map((e) => `job=${e.id}`).join('&')}`);
    show(entries);
  } catch (error) {
    showError(error);
  }
}

async function compareAdd() {
  const id = ui.compareId.value.trim();
  if (!id) return;
  clearError();
  setState('loading');
  try {
    const entry = await load(id);
    show([...state.entries, entry]);
    ui.compareId.value = '';
  } catch (error) {
    showError(error);
  }
}

function fillTable() {
  ui.energies.replaceChildren(
    ...state.entries.map((entry) => {
      const r = entry.motion.result;
      const row = document.createElement('tr');
      const swatch = document.createElement('span');
      swatch.className = 'swatch';
      swatch.style.background = entry.color;
      const link = document.createElement('a');
      link.href = `?job=${encodeURIComponent(entry.id)}`;
      link.textContent = entry.name;
      const name = document.createElement('th');
      name.scope = 'row';
      name.append(swatch, link);
      const cells = [
        r.energy.objective,
        r.energy.e1,
        r.energy.e2,
        r.energy.e2_barycentric,
        r.energy.e2_rotational,
        r.energy.fit,
      ].map((x) => {
        const cell = document.createElement('td');
        cell.textContent = format(x);
        return cell;
      });
      const iterations = document.createElement('td');
      iterations.textContent = `${r.convergence.iterations} (${r.convergence.reason})`;
      row.append(name, ...cells, iterations);
      return row;
    }),
  );
}

function offerDownloads(entry) {
  ui.permalink.href = `?job=${encodeURIComponent(entry.id)}`;
  ui.permalink.textContent = `link to job ${entry.id}`;
  ui.downloads.hidden = false;
  for (const button of ui.downloads.querySelectorAll('button[data-kind]')) {
    button.onclick = async () => {
      try {
        const blob = await api.document(entry.id, button.dataset.kind);
        const a = document.createElement('a');
        a.href = URL.createObjectURL(blob);
        a.download = `motion-${entry.id}.${api.DOCUMENTS[button.dataset.kind].extension}`;
        document.body.append(a);
        a.click();
        a.remove();
        setTimeout(() => URL.revokeObjectURL(a.href), 10000);
      } catch (error) {
        showError(error);
      }
    };
  }
}

// ------------------------------------------------------------ drawing

function primary() {
  return state.entries[0]?.motion ?? null;
}

function render() {
  if (!primary()) return;
  state.drawn = view.render(state.time);
}

function setTime(t) {
  const m = primary();
  if (!m) return;
  state.time = t;
  ui.scrub.value = String(m.wrap(t));
  ui.time.value = m.wrap(t).toFixed(3);
  render();
  drawCursor();
}

function drawPlots() {
  drawSpeeds();
  drawDensity();
  drawConvergence();
}

function drawSpeeds() {
  const m = primary();
  if (!m) return;
  const speeds = m.speeds();
  const xs = speeds.map((s) => s.time);
  plot(
    ui.speedPlot,
    [
      { name: 'barycenter speed', color: '#c8551f', xs, ys: speeds.map((s) => s.speed) },
      { name: 'angular speed (rad)', color: '#1f5fbf', xs, ys: speeds.map((s) => s.angular) },
    ],
    { title: 'Speed and angular speed', xLabel: 'time', cursor: m.wrap(state.time) },
  );
}

function drawDensity() {
  const m = primary();
  if (!m) return;
  const density = m.density();
  const xs = density.map((d) => d.time);
  const { e1, e2 } = m.scene.energy;
  const series = [];
  // Each integrand with its integral beside the result's energy: they agree
  // to the discretization's accuracy.
  if (e2 > 0) {
    const ys = density.map((d) => e2 * d.e2);
    series.push({
      name: `e2·Σw|x''|², ∫ ${format(integral(xs, ys))} (e2·E2 ${format(e2 * m.result.energy.e2)})`,
      color: '#6a3fb5',
      xs,
      ys,
    });
  }
  if (e1 > 0) {
    const ys = density.map((d) => e1 * d.e1);
    series.push({
      name: `e1·Σw|x'|², ∫ ${format(integral(xs, ys))} (e1·E1 ${format(e1 * m.result.energy.e1)})`,
      color: '#0f8a8a',
      xs,
      ys,
    });
  }
  plot(ui.densityPlot, series, { title: 'Energy density', xLabel: 'time', cursor: m.wrap(state.time) });
}

function drawConvergence() {
  const m = primary();
  const shown = state.live.length > 0 || !m ? state.live : m.result.convergence.history;
  const xs = shown.map((h) => h.iteration);
  plot(
    ui.convergencePlot,
    [
      { name: 'objective', color: '#c8551f', xs, ys: shown.map((h) => h.objective), marks: true },
      { name: 'gradient norm', color: '#1f5fbf', xs, ys: shown.map((h) => h.gradient_norm), marks: true },
    ],
    { title: 'Convergence (log scale)', xLabel: 'Newton iteration', log: true },
  );
}

// The plots' time cursors, redrawn at most every 100 ms while playing.
let cursorDrawn = 0;
function drawCursor() {
  const now = performance.now();
  if (state.playing && now - cursorDrawn < 100) return;
  cursorDrawn = now;
  drawSpeeds();
  drawDensity();
}

// ------------------------------------------------------------ playback

function setPlaying(playing) {
  state.playing = playing && primary() !== null;
  ui.play.textContent = state.playing ? 'Pause' : 'Play';
  ui.play.setAttribute('aria-pressed', String(state.playing));
  state.lastFrame = null;
  if (state.playing) requestAnimationFrame(frame);
}

function frame(now) {
  if (!state.playing) return;
  const m = primary();
  if (state.lastFrame !== null) {
    let t = m.wrap(state.time) + ((now - state.lastFrame) / 1000) * Number(ui.speed.value);
    if (t > m.end) {
      if (ui.loop.checked) t = m.start + ((t - m.start) % (m.duration || 1));
      else {
        t = m.end;
        setTime(t);
        setPlaying(false);
        return;
      }
    }
    setTime(t);
  } else if (m.wrap(state.time) >= m.end && !ui.loop.checked) {
    setTime(m.start);
  }
  state.lastFrame = now;
  requestAnimationFrame(frame);
}

function step(fraction) {
  const m = primary();
  if (!m) return;
  setPlaying(false);
  setTime(Math.min(m.end, Math.max(m.start, m.wrap(state.time) + fraction * m.duration)));
}

// Space plays or pauses, the arrows scrub (a hundredth of the motion, a
// tenth with Shift), wherever the focus is but in a text field or menu.
document.addEventListener('keydown', (e) => {
  const t = e.target;
  const typing = t instanceof HTMLTextAreaElement || t instanceof HTMLSelectElement || (t instanceof HTMLInputElement && t.type !== 'range' && t.type !== 'checkbox');
  if (typing || e.altKey || e.ctrlKey || e.metaKey) return;
  if (e.key === ' ' && !(t instanceof HTMLButtonElement)) {
    e.preventDefault();
    setPlaying(!state.playing);
  } else if ((e.key === 'ArrowRight' || e.key === 'ArrowLeft') && t !== ui.scrub) {
    e.preventDefault();
    step((e.key === 'ArrowRight' ? 1 : -1) * (e.shiftKey ? 0.1 : 0.01));
  }
});

// ------------------------------------------------------------ wiring

ui.play.addEventListener('click', () => setPlaying(!state.playing));
ui.scrub.addEventListener('input', () => {
  setPlaying(false);
  setTime(Number(ui.scrub.value));
});
ui.ghosts.addEventListener('change', () => {
  view.show.ghosts = ui.ghosts.checked;
  render();
});
ui.paths.addEventListener('change', () => {
  view.show.paths = ui.paths.checked;
  render();
});
ui.submit.addEventListener('click', submitEditor);
ui.cancel.addEventListener('click', cancelFollowed);
ui.compareTrio.addEventListener('click', compareTrio);
ui.compareAdd.addEventListener('click', compareAdd);
ui.token.value = sessionStorage.getItem('motion-design-token') ?? '';
api.setToken(ui.token.value);
ui.token.addEventListener('change', () => {
  api.setToken(ui.token.value);
  sessionStorage.setItem('motion-design-token', ui.token.value.trim());
  // A start refused for want of the token is tried again with it.
  if (!state.started) start();
});
ui.loadExample.addEventListener('click', async () => {
  try {
    ui.text.value = await api.example(ui.example.value);
    clearError();
  } catch (error) {
    showError(error);
  }
});
window.addEventListener('resize', () => {
  render();
  drawPlots();
});


// For tests and the curious: poseAt(t) is the pose drawn at time t
// (playback pauses), as {time, rotation: {w, x, y, z}, translation, points},
// the points being the feature points' world positions as drawn; camera()
// is the 3D view's camera.
window.motionDesignViewer = {
  poseAt(t) {
    setPlaying(false);
    setTime(t);
    return state.drawn && JSON.parse(JSON.stringify(state.drawn));
  },
  jobs: () => state.entries.map((e) => e.id),
  camera: () => ({ yaw: view.yaw, pitch: view.pitch, distance: view.distance, target: [...view.target] }),
};

async function start() {
  setState('loading');
  try {
    const { examples } = await api.examples();
    ui.example.replaceChildren(
      ...examples.map(({ name }) => {
        const option = document.createElement('option');
        option.value = name;
        option.textContent = name;
        return option;
      }),
    );
    if (examples.some((e) => e.name === 'issue-example')) ui.example.value = 'issue-example';
    ui.text.value = await api.example(ui.example.value);
  } catch (error) {
    showError(error);
    return;
  }
  state.started = true;
  clearError();
  const ids = new URLSearchParams(location.search).getAll('job').filter((id) => id);
  if (ids.length > 0) await openJobs(ids);
  else {
    say('load an example or write a job, then solve it');
    setState('ready');
  }
}

start();
