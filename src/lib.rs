//! The `springwatch` launcher: one binary for the model tools, the pipeline and the operator
//! commands. Each subcommand lives in [`commands`]; `main` only parses and dispatches.

pub mod args;
pub mod commands;
pub mod daemons;
pub mod evaluate;
pub mod latency;
pub mod pipeline;
pub mod plant;
pub mod proc;
pub mod sources;
pub mod supervisor;
