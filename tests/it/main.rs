//! Integration tests, built as one binary: one file per scenario.

mod bags;
mod cli;
mod fuzz_corpus;
mod hardening;
mod kinematics;
mod pictures;
mod planning;
mod properties;
mod ros;
mod scans;
mod service;
mod synthetic;
mod tls;
