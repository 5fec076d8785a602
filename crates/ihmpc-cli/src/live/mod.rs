//! Live views: a simulation advanced in real time by a controller, served to a browser page
//! that draws it and sends commands back (pushes, resets, model changes).
//!
//! [`http`] is the HTTP/1.1 server they share (hyper, local use, refusing other pages);
//! [`hopper`] is the planar hopper under IHMPC (`ihmpc hopper live`).

pub mod hopper;
pub mod http;
