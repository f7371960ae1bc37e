//! Cross-crate tests of the `laser` tool, in one test binary.

mod analyze_cli;
mod bridge_cli;
mod bus;
mod camera_cli;
mod faults;
mod fleet;
mod foxglove_cli;
mod frf_cli;
mod fuzz_corpus;
mod hw_echo;
mod hw_gains;
mod identify;
mod layering;
mod python_control;
mod record_cli;
mod report_cli;
mod router_cli;
mod secure_bus;
mod security;
mod ssh;
mod support;
mod tui_bus;
mod tui_pty;
mod twin_bus;
