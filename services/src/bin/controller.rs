//! The controller process of the slipstream stack.

fn main() -> std::process::ExitCode {
    slipstream_services::roles::main(slipstream_schemas::Role::Controller)
}
