//! The `stereovo` command; all logic lives in `stereovo::cli`.
fn main() {
    std::process::exit(stereovo::cli::main_with_args(std::env::args().collect()));
}
