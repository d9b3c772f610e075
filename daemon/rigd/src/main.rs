//! rigd: the structured-light face-capture daemon and its command-line tools

fn main() {}
