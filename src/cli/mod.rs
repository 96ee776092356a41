//! Subcommands of `neat-rt`, one module each.

pub mod args;
pub mod bench;
pub mod bev;
pub mod cameras;
pub mod can;
pub mod control;
pub mod demo;
pub mod export;
pub mod export_int8;
pub mod infer;
pub mod log;
pub mod plant;
pub mod report;
pub mod run;
pub mod tune;
