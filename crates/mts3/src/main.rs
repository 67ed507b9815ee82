//! The `mts3` command-line program.

fn main() {
    println!("mts3 {}", env!("CARGO_PKG_VERSION"));
}
