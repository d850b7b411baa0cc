//! motion-design: smooth, energy-minimizing rigid-body motions through key
//! poses, as a library, a command-line tool and an HTTP/JSON service.
//!
//! # Layout
//! - [`motion`]: the mathematics (seed "Variational motion design"): bodies,
//!   poses, the time grid, the discrete energies, the objective as a sum of
//!   terms (`terms/`), the block-banded and square-root solves (`linalg/`),
//!   the Riemannian Newton method with its initial guesses and grid
//!   sequencing, sampling and the convergence report. Pure and synchronous.
//! - [`schema`]: the wire format only: the JSON job and result, validation
//!   with JSON pointers, conversion into `motion` types and back. Shared by
//!   the CLI and HTTP.
//! - [`export`]: what draws a solved job: the glTF 2.0 animation and the SVG
//!   picture (with the plain cubic spline it compares against), and the
//!   choice among the documents a job can be answered with.
//! - [`service`]: the HTTP face: router, handlers, job store, solver pool,
//!   metrics, shutdown.
//!
//! - [`allocator`]: the binaries' allocator: the system's, with large
//!   blocks on transparent huge pages (why: its docs).
//!
//! Arrows point down: `service -> export -> schema -> motion` (the service
//! also calls `schema`).

pub mod allocator;
pub mod export;
pub mod motion;
pub mod schema;
pub mod service;
