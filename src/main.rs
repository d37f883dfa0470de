//! The `payload-mpc` command line: parse the arguments, run the command, exit with its code.

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
