//! The `ihmpc` command-line program ([`cli`]) and the hopper's live view in the browser
//! ([`live`]), users of the [`ihmpc`] library and of the paper's systems and experiments
//! ([`ihmpc_paper`]).

#![deny(missing_docs)]

pub mod cli;
pub mod live;
