//! motion-design: smooth, energy-minimizing rigid-body motions through key
//! poses, as a library, a command-line tool and an HTTP/JSON service.
//!
//! # Layout
//! - [`motion`]: the mathematics (seed "Variational motion design"): bodies,
//!   poses, the time grid, the discrete energies, the block-banded solve and
//!   the Riemannian Newton method. Pure and synchronous.
//! - [`schema`]: the JSON job and result, validation with JSON pointers,
//!   conversion into `motion` types and back. Shared by the CLI and HTTP.
//! - [`service`]: the HTTP face: router, handlers, job store, solver pool,
//!   metrics, shutdown.
//!
//! Arrows point down: `service -> schema -> motion`.

pub mod motion;
pub mod schema;
pub mod service;
