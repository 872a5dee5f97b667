//! Empty: a build script makes cargo resolve the `[build-dependencies]` above, which pin the
//! features of crates that build scripts and proc-macros use (cargo's resolver 2 resolves them
//! apart from the target's).
fn main() {}
