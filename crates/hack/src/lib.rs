//! The workspace-hack crate: no code, only dependencies.
//!
//! Cargo resolves features per command: `cargo test -p actorcast-zoo` leaves out the other members'
//! dev-dependencies and the zoo's `wgpu` feature, so `either`, `ciborium`, `burn` and some 50 other
//! crates get other features than in `cargo test --workspace`, and burn, cubecl and wgpu are compiled
//! again (13+ minutes on 2 cores). This crate depends on each of those crates with the workspace's
//! features; every member has it as a dev-dependency (`actorcast-xtask` as a dependency, since
//! `cargo xtask` builds no dev-dependencies), so every command resolves the same feature set and
//! reuses one build. Downstream crates never see it (dev-dependencies do not propagate), so the
//! zoo's CPU-only default stays what they get.
//!
//! `cargo xtask features` checks that every command resolves one feature set (CI runs it);
//! `cargo xtask features --write` regenerates `Cargo.toml` after a dependency change.
