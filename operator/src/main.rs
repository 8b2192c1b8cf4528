//! `teleop-operator`: the operator station.
//!
//! Not built yet: the haptic device layer, mapping, 35:1 force feedback and the terminal UI
//! arrive with the operator issue. Until then this binary says so and exits non-zero.

fn main() -> std::process::ExitCode {
    if std::env::args().any(|a| a == "--help" || a == "-h") {
        println!("teleop-operator: operator station (haptic device, force feedback, UI).");
        println!("Not implemented yet: it arrives with the operator-station issue.");
        return std::process::ExitCode::SUCCESS;
    }
    eprintln!("teleop-operator is not implemented yet (operator-station issue); nothing to run");
    std::process::ExitCode::FAILURE
}
