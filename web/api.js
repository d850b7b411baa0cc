// The service's HTTP API as the viewer uses it. Every failure arrives as an
// RFC 9457 problem document; it is thrown as a Problem, whose `errors` name
// the job's fields by JSON pointer.

export class Problem extends Error {
  constructor(document, status) {
    super(document.detail || document.title || `HTTP ${status}`);
    this.document = document;
    this.status = status;
    this.errors = Array.isArray(document.errors) ? document.errors : [];
  }
}

let token = '';

// The bearer token of a server started with --api-token ('' for none).
export function setToken(value) {
  token = value.trim();
}

async function request(path, { method = 'GET', body, accept = 'application/json' } = {}) {
  const headers = { Accept: accept };
  if (body !== undefined) headers['Content-Type'] = 'application/json';
  if (token) headers.Authorization = `Bearer ${token}`;
  const response = await fetch(path, { method, headers, body });
  if (!response.ok) {
    const text = await response.text();
    let document;
    try {
      document = JSON.parse(text);
    } catch {
      document = { title: `HTTP ${response.status}`, detail: text.slice(0, 300) };
    }
    throw new Problem(document, response.status);
  }
  return response;
}

async function json(path, options) {
  return (await request(path, options)).json();
}

export const examples = () => json('/v1/examples');

export async function example(name) {
  return (await request(`/v1/examples/${encodeURIComponent(name)}`)).text();
}

// Queues the job (its text as typed) and answers with the job's view.
export const submit = (text) => json('/v1/jobs', { method: 'POST', body: text });

export const job = (id) => json(`/v1/jobs/${encodeURIComponent(id)}`);

export const cancel = (id) => json(`/v1/jobs/${encodeURIComponent(id)}/cancel`, { method: 'POST' });

// The result document, whatever the job's output.format.
export const result = (id) => json(`/v1/jobs/${encodeURIComponent(id)}/result`);

export const scene = (id) => json(`/v1/jobs/${encodeURIComponent(id)}/scene`);

// The documents a finished job is offered as, for download.
export const DOCUMENTS = {
  json: { path: 'result', accept: 'application/json', extension: 'json' },
  gltf: { path: 'result', accept: 'model/gltf+json', extension: 'gltf' },
  svg: { path: 'plot.svg', accept: 'image/svg+xml', extension: 'svg' },
};

export async function document(id, kind) {
  const { path, accept } = DOCUMENTS[kind];
  return (await request(`/v1/jobs/${encodeURIComponent(id)}/${path}`, { accept })).blob();
}
