//! `cargo xtask features`: every way of building the workspace resolves one feature set, so burn,
//! cubecl and wgpu are compiled once (`crates/hack`).
//!
//! Cargo resolves features per command: `cargo test -p actorcast-zoo` leaves out the other members'
//! dev-dependencies, `cargo xtask` builds no dev-dependencies at all, and either change of a
//! low crate's features (`either`'s `use_std`, say) rebuilds everything above it. This check asks
//! cargo for the exact units each command would compile (`--unit-graph`, with `RUSTC_BOOTSTRAP=1`
//! since the flag is unstable; nothing is built) and fails when a command would compile a
//! third-party unit (package, target, features, profile) that `cargo test --release --workspace`
//! does not. `--write` regenerates `crates/hack/Cargo.toml`: it pins every package that any command
//! builds with other features to the workspace build's features, until no command differs.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::Command;

use anyhow::{Context, bail};
use serde_json::Value;

/// Options of `cargo xtask features`.
#[derive(clap::Args)]
pub struct Args {
    /// Regenerate `crates/hack/Cargo.toml` (after a dependency change), then check.
    #[arg(long)]
    pub write: bool,
}

/// What makes one compiled artifact of a third-party package: everything of cargo's unit but the
/// profile's name (`bench` inherits `release`) and its dependency indices.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
struct UnitKey {
    pkg_id: String,
    target: String,
    mode: String,
    profile: String,
    features: Vec<String>,
}

impl UnitKey {
    /// `name@version` of the package.
    fn package(&self) -> &str {
        self.pkg_id.rsplit('#').next().unwrap_or(&self.pkg_id)
    }

    /// A library unit built for the host (build scripts, proc-macros): release builds them at
    /// opt-level 0, the target's at 3.
    fn is_host(&self) -> bool {
        self.profile.contains("\"opt_level\":\"0\"")
    }

    fn is_lib(&self) -> bool {
        self.mode == "\"build\"" && (self.target.contains("\"lib\"") || self.target.contains("\"proc-macro\""))
    }
}

/// The workspace's own build, the reference, and the commands that must reuse it.
const REFERENCE: &[&str] = &["test", "--release", "--workspace", "--no-run"];

fn commands(members: &[String]) -> Vec<(String, Vec<String>)> {
    let s = |v: &[&str]| v.iter().map(|a| a.to_string()).collect::<Vec<_>>();
    let mut out = vec![
        ("cargo xtask …".to_string(), s(&["build", "--release", "--package", "actorcast-xtask", "--bins"])),
        ("cargo build --release --workspace".to_string(), s(&["build", "--release", "--workspace"])),
        ("cargo build --release --workspace --all-targets".to_string(), s(&["build", "--release", "--workspace", "--all-targets"])),
        ("cargo bench -p actorcast-benches".to_string(), s(&["bench", "--package", "actorcast-benches", "--no-run"])),
    ];
    for m in members {
        out.push((format!("cargo test --release -p {m}"), s(&["test", "--release", "--package", m, "--no-run"])));
    }
    out
}

fn cargo() -> String {
    std::env::var("CARGO").unwrap_or_else(|_| "cargo".into())
}

/// The unit graph of `cargo <args>`, parsed.
fn unit_graph(args: &[String]) -> anyhow::Result<Value> {
    let out = Command::new(cargo())
        .args(args)
        .args(["--unit-graph", "-Z", "unstable-options"])
        .env("RUSTC_BOOTSTRAP", "1")
        .output()
        .with_context(|| format!("running cargo {}", args.join(" ")))?;
    if !out.status.success() {
        bail!("`cargo {} --unit-graph` failed: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim());
    }
    serde_json::from_slice(&out.stdout).with_context(|| format!("parsing the unit graph of `cargo {}`", args.join(" ")))
}

/// The third-party units of a unit graph.
fn units(graph: &Value) -> anyhow::Result<BTreeSet<UnitKey>> {
    let list = graph["units"].as_array().context("unit graph without `units`")?;
    let mut out = BTreeSet::new();
    for u in list {
        let pkg_id = u["pkg_id"].as_str().context("unit without `pkg_id`")?;
        if pkg_id.starts_with("path+") {
            continue;
        }
        let mut profile = u["profile"].clone();
        if let Some(p) = profile.as_object_mut() {
            p.remove("name");
        }
        let target = serde_json::json!({ "name": u["target"]["name"], "kind": u["target"]["kind"] });
        let features =
            u["features"].as_array().map(|f| f.iter().filter_map(|x| x.as_str().map(String::from)).collect()).unwrap_or_default();
        out.insert(UnitKey {
            pkg_id: pkg_id.to_string(),
            target: target.to_string(),
            mode: u["mode"].to_string(),
            profile: profile.to_string(),
            features,
        });
    }
    Ok(out)
}

/// The workspace members' package names.
fn members() -> anyhow::Result<Vec<String>> {
    let out = Command::new(cargo()).args(["metadata", "--no-deps", "--format-version", "1"]).output().context("running cargo metadata")?;
    if !out.status.success() {
        bail!("cargo metadata failed: {}", String::from_utf8_lossy(&out.stderr).trim());
    }
    let meta: Value = serde_json::from_slice(&out.stdout).context("parsing cargo metadata")?;
    let packages = meta["packages"].as_array().context("cargo metadata without `packages`")?;
    Ok(packages.iter().filter_map(|p| p["name"].as_str()).filter(|n| *n != "actorcast-hack").map(String::from).collect())
}

/// Every command's units that the reference does not build, by command.
fn differences(reference: &BTreeSet<UnitKey>, members: &[String]) -> anyhow::Result<Vec<(String, Vec<UnitKey>)>> {
    let mut out = Vec::new();
    for (name, args) in commands(members) {
        let extra: Vec<UnitKey> = units(&unit_graph(&args)?)?.into_iter().filter(|u| !reference.contains(u)).collect();
        out.push((name, extra));
    }
    Ok(out)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let members = members()?;
    let reference_args: Vec<String> = REFERENCE.iter().map(|a| a.to_string()).collect();
    if args.write {
        write_hack(&members, &reference_args)?;
    }
    let reference = units(&unit_graph(&reference_args)?)?;
    let diffs = differences(&reference, &members)?;
    let mut failed = false;
    for (name, extra) in &diffs {
        if extra.is_empty() {
            eprintln!("ok    {name}");
            continue;
        }
        failed = true;
        eprintln!("FAIL  {name}: {} third-party units that `cargo {}` does not build, e.g.", extra.len(), REFERENCE.join(" "));
        for u in extra.iter().take(5) {
            let want: Vec<&UnitKey> = reference.iter().filter(|r| r.pkg_id == u.pkg_id && r.target == u.target).collect();
            let want: Vec<String> = want.iter().map(|r| format!("[{}]", r.features.join(","))).collect();
            eprintln!("        {} features [{}] (workspace: {})", u.package(), u.features.join(","), want.join(" "));
        }
    }
    if failed {
        bail!(
            "some commands resolve other features than the workspace build, so they would compile burn and its dependencies again: \
             run `cargo xtask features --write` to regenerate crates/hack/Cargo.toml (see crates/hack/src/lib.rs)"
        );
    }
    eprintln!("one feature set: {} commands reuse the units of `cargo {}`", diffs.len(), REFERENCE.join(" "));
    Ok(())
}

/// Regenerates `crates/hack/Cargo.toml`, pinning packages until every command's units are the
/// reference's.
fn write_hack(members: &[String], reference_args: &[String]) -> anyhow::Result<()> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../crates/hack/Cargo.toml");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let head = text.split("[dependencies]").next().unwrap_or(&text).to_string();
    let mut pinned: BTreeSet<String> = BTreeSet::new();
    for round in 0..8 {
        let graph = unit_graph(reference_args)?;
        let reference = units(&graph)?;
        // What the file pins already: the hack's direct dependencies.
        pinned.extend(hack_dependencies(&graph)?);
        let diffs = differences(&reference, members)?;
        let new: BTreeSet<String> =
            diffs.iter().flat_map(|(_, d)| d.iter().map(|u| u.pkg_id.clone())).filter(|p| !pinned.contains(p)).collect();
        if new.is_empty() {
            return Ok(());
        }
        pinned.extend(new);
        actorcast_scene::write_atomic(&path, format!("{head}{}", sections(&reference, &pinned)).as_bytes())?;
        eprintln!("round {round}: {} packages pinned", pinned.len());
    }
    bail!("the feature sets did not settle after 8 rounds of pinning")
}

/// The package ids of the hack crate's direct dependencies in a unit graph.
fn hack_dependencies(graph: &Value) -> anyhow::Result<BTreeSet<String>> {
    let list = graph["units"].as_array().context("unit graph without `units`")?;
    let mut out = BTreeSet::new();
    for u in list.iter().filter(|u| u["pkg_id"].as_str().is_some_and(|p| p.starts_with("path+") && p.contains("actorcast-hack@"))) {
        for d in u["dependencies"].as_array().into_iter().flatten() {
            let Some(i) = d["index"].as_u64() else { continue };
            if let Some(p) = list.get(i as usize).and_then(|t| t["pkg_id"].as_str()).filter(|p| !p.starts_with("path+")) {
                out.insert(p.to_string());
            }
        }
    }
    Ok(out)
}

/// The `[dependencies]` (target units) and `[build-dependencies]` (host units) sections pinning
/// `pinned` packages to the reference's features.
fn sections(reference: &BTreeSet<UnitKey>, pinned: &BTreeSet<String>) -> String {
    let mut by_kind: [BTreeMap<String, BTreeSet<String>>; 2] = [BTreeMap::new(), BTreeMap::new()];
    for u in reference.iter().filter(|u| u.is_lib() && pinned.contains(&u.pkg_id)) {
        by_kind[usize::from(u.is_host())].entry(u.package().to_string()).or_default().extend(u.features.iter().cloned());
    }
    let mut versions: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for p in by_kind.iter().flat_map(|k| k.keys()) {
        let (name, v) = p.split_once('@').unwrap_or((p, ""));
        versions.entry(name.to_string()).or_default().insert(v.to_string());
    }
    let line = |package: &str, features: &BTreeSet<String>| {
        let (name, v) = package.split_once('@').unwrap_or((package, ""));
        let mut s = if versions[name].len() > 1 {
            let mut it = v.split('.');
            let (major, minor) = (it.next().unwrap_or("0"), it.next().unwrap_or("0"));
            format!("{name}-{major}_{minor} = {{ package = \"{name}\", version = \"{v}\"")
        } else {
            format!("{name} = {{ version = \"{v}\"")
        };
        if !features.contains("default") {
            s.push_str(", default-features = false");
        }
        let rest: Vec<String> = features.iter().filter(|f| *f != "default").map(|f| format!("\"{f}\"")).collect();
        if !rest.is_empty() {
            s.push_str(&format!(", features = [{}]", rest.join(", ")));
        }
        s + " }\n"
    };
    let mut out = String::from("[dependencies]\n");
    out.extend(by_kind[0].iter().map(|(p, f)| line(p, f)));
    out.push_str("\n[build-dependencies]\n");
    out.extend(by_kind[1].iter().map(|(p, f)| line(p, f)));
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn unit(pkg: &str, kind: &str, opt: &str, features: &[&str]) -> Value {
        serde_json::json!({
            "pkg_id": pkg,
            "target": { "kind": [kind], "name": pkg.rsplit('#').next().unwrap().split('@').next().unwrap() },
            "profile": { "name": "release", "opt_level": opt },
            "mode": "build",
            "features": features,
            "dependencies": [],
        })
    }

    const REG: &str = "registry+https://github.com/rust-lang/crates.io-index#";

    #[test]
    fn units_skip_workspace_packages_and_ignore_the_profile_name() {
        let mut bench = unit(&format!("{REG}either@1.19.0"), "lib", "3", &["use_std"]);
        bench["profile"]["name"] = "bench".into();
        let graph = serde_json::json!({ "units": [
            unit("path+file:///w/crates/zoo#actorcast-zoo@0.1.0", "lib", "3", &[]),
            unit(&format!("{REG}either@1.19.0"), "lib", "3", &["use_std"]),
            bench,
        ]});
        let u = units(&graph).unwrap();
        assert_eq!(u.len(), 1, "{u:?}");
        let only = u.iter().next().unwrap();
        assert_eq!(only.package(), "either@1.19.0");
        assert!(only.is_lib() && !only.is_host());
    }

    #[test]
    fn a_unit_with_other_features_is_a_difference() {
        let reference =
            units(&serde_json::json!({ "units": [unit(&format!("{REG}either@1.19.0"), "lib", "3", &["std", "use_std"])] })).unwrap();
        let other = units(&serde_json::json!({ "units": [unit(&format!("{REG}either@1.19.0"), "lib", "3", &[])] })).unwrap();
        assert!(other.iter().any(|u| !reference.contains(u)));
        assert!(reference.iter().all(|u| reference.contains(u)));
    }

    #[test]
    fn sections_pin_target_and_host_features_and_rename_two_versions() {
        let graph = serde_json::json!({ "units": [
            unit(&format!("{REG}syn@2.0.119"), "lib", "0", &["default", "full"]),
            unit(&format!("{REG}syn@3.0.10"), "lib", "0", &["full"]),
            unit(&format!("{REG}either@1.19.0"), "lib", "3", &["std", "use_std"]),
            unit(&format!("{REG}rayon@1.12.0"), "lib", "3", &[]),
        ]});
        let reference = units(&graph).unwrap();
        let pinned: BTreeSet<String> = ["syn@2.0.119", "syn@3.0.10", "either@1.19.0"].iter().map(|p| format!("{REG}{p}")).collect();
        let text = sections(&reference, &pinned);
        let (deps, build) = text.split_once("[build-dependencies]").unwrap();
        assert!(deps.contains("either = { version = \"1.19.0\", default-features = false, features = [\"std\", \"use_std\"] }"), "{text}");
        assert!(!text.contains("rayon"), "unpinned packages stay out: {text}");
        assert!(build.contains("syn-2_0 = { package = \"syn\", version = \"2.0.119\", features = [\"full\"] }"), "{text}");
        assert!(
            build.contains("syn-3_0 = { package = \"syn\", version = \"3.0.10\", default-features = false, features = [\"full\"] }"),
            "{text}"
        );
    }
}
