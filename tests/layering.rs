//! The walls between the crates, read from `cargo metadata`: the pure
//! crates reach no I/O stack, the dashboard does not reach the bridge, and
//! no library reaches the `laser` binary's package (docs/architecture.md).

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::process::Command;

use serde_json::Value;

/// What a process needs and a pure crate must never reach.
const PROCESS_STACK: [&str; 7] = [
    "zenoh",
    "tokio",
    "clap",
    "anyhow",
    "crossterm",
    "russh",
    "mcap",
];

/// The crates that are pure as a whole.
const PURE: [&str; 2] = ["twin", "laser-bus"];

/// The crates whose pure core is what builds without their `app` feature,
/// with what that core may use of [`PROCESS_STACK`] (the recordings' core
/// is the MCAP writer and reader).
const PURE_CORES: [(&str, &[&str]); 2] = [("bridge", &[]), ("recordings", &["mcap"])];

/// The package of the `laser` binary.
const BINARY: &str = "laser";

/// The dependency graph of the workspace: for each package, the packages
/// it depends on for its library (build and dev dependencies left out),
/// with whether the dependency is optional in the package's manifest.
struct Graph {
    name: HashMap<String, String>,
    members: Vec<String>,
    deps: HashMap<String, Vec<(String, bool)>>,
}

impl Graph {
    fn from_metadata(meta: &Value) -> Self {
        let mut name = HashMap::new();
        let mut optional: HashMap<(String, String), bool> = HashMap::new();
        for p in meta["packages"].as_array().into_iter().flatten() {
            let id = p["id"].as_str().unwrap_or_default().to_owned();
            name.insert(
                id.clone(),
                p["name"].as_str().unwrap_or_default().to_owned(),
            );
            for d in p["dependencies"].as_array().into_iter().flatten() {
                if d["kind"].is_null() {
                    let dep = d["name"].as_str().unwrap_or_default().to_owned();
                    let opt = d["optional"].as_bool().unwrap_or(false);
                    optional.insert((id.clone(), dep), opt);
                }
            }
        }
        let mut deps: HashMap<String, Vec<(String, bool)>> = HashMap::new();
        for node in meta["resolve"]["nodes"].as_array().into_iter().flatten() {
            let id = node["id"].as_str().unwrap_or_default().to_owned();
            let mut out = Vec::new();
            for d in node["deps"].as_array().into_iter().flatten() {
                let normal = d["dep_kinds"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .any(|k| k["kind"].is_null());
                if !normal {
                    continue;
                }
                let pkg = d["pkg"].as_str().unwrap_or_default().to_owned();
                let dep_name = name.get(&pkg).cloned().unwrap_or_default();
                let opt = optional
                    .get(&(id.clone(), dep_name))
                    .copied()
                    .unwrap_or(false);
                out.push((pkg, opt));
            }
            deps.insert(id, out);
        }
        let members = meta["workspace_members"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|m| m.as_str().map(str::to_owned))
            .collect();
        Self {
            name,
            members,
            deps,
        }
    }

    fn id_of(&self, package: &str) -> Option<&String> {
        self.members.iter().find(|id| self.name[*id] == package)
    }

    /// Every package `package` reaches, each with the chain that reaches
    /// it; `with_optional` false leaves out the optional dependencies of
    /// workspace members (what builds without their features).
    fn reach(&self, package: &str, with_optional: bool) -> BTreeMap<String, Vec<String>> {
        let mut chains = BTreeMap::new();
        let Some(start) = self.id_of(package) else {
            return chains;
        };
        let mut parent: HashMap<&String, &String> = HashMap::new();
        let mut queue = VecDeque::from([start]);
        while let Some(id) = queue.pop_front() {
            let member = self.members.contains(id);
            for (dep, optional) in self.deps.get(id).into_iter().flatten() {
                if (*optional && member && !with_optional)
                    || dep == start
                    || parent.contains_key(dep)
                {
                    continue;
                }
                parent.insert(dep, id);
                queue.push_back(dep);
            }
        }
        for &reached in parent.keys() {
            let mut chain = vec![self.name[reached].clone()];
            let mut at = reached;
            while let Some(&up) = parent.get(at) {
                chain.push(self.name[up].clone());
                at = up;
            }
            chain.reverse();
            chains.entry(self.name[reached].clone()).or_insert(chain);
        }
        chains
    }
}

/// Every arrow that must not exist, as a sentence with the chain that
/// makes it.
fn violations(meta: &Value) -> Vec<String> {
    let graph = Graph::from_metadata(meta);
    let mut found = Vec::new();
    let mut forbid = |package: &str, with_optional: bool, banned: &[&str], why: &str| {
        for (reached, chain) in graph.reach(package, with_optional) {
            if banned.contains(&reached.as_str()) {
                found.push(format!(
                    "{package} reaches {reached} ({why}): {}",
                    chain.join(" -> ")
                ));
            }
        }
    };
    for package in PURE {
        forbid(package, true, &PROCESS_STACK, "a pure crate");
    }
    for (package, allowed) in PURE_CORES {
        let banned: Vec<&str> = PROCESS_STACK
            .into_iter()
            .filter(|c| !allowed.contains(c))
            .collect();
        forbid(package, false, &banned, "its core without `app`");
    }
    forbid(
        "tui",
        true,
        &["bridge"],
        "the dashboard never uses the bridge",
    );
    for id in &graph.members {
        let package = graph.name[id].clone();
        if package != BINARY {
            forbid(
                &package,
                true,
                &[BINARY],
                "a library never reaches the binary",
            );
        }
    }
    found
}

fn metadata() -> Value {
    let cargo = option_env!("CARGO").unwrap_or("cargo");
    let out = Command::new(cargo)
        .args(["metadata", "--format-version", "1"])
        .current_dir(crate::support::repo_root())
        .output()
        .expect("cargo metadata runs");
    assert!(
        out.status.success(),
        "cargo metadata: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("cargo metadata gives JSON")
}

/// A copy of `meta` in which `from` depends on `to` (a package of the
/// metadata), as a wrong import would make it.
fn with_arrow(meta: &Value, from: &str, to: &str) -> Value {
    let mut meta = meta.clone();
    let id = |name: &str| {
        meta["packages"]
            .as_array()
            .and_then(|ps| ps.iter().find(|p| p["name"] == name))
            .map(|p| p["id"].clone())
            .unwrap_or_else(|| panic!("{name} in the metadata"))
    };
    let (from_id, to_id) = (id(from), id(to));
    let nodes = meta["resolve"]["nodes"].as_array_mut().expect("nodes");
    let node = nodes
        .iter_mut()
        .find(|n| n["id"] == from_id)
        .expect("the node");
    node["deps"]
        .as_array_mut()
        .expect("deps")
        .push(serde_json::json!({"name": to, "pkg": to_id, "dep_kinds": [{"kind": null}]}));
    meta
}

#[test]
fn the_crates_keep_their_walls() {
    let found = violations(&metadata());
    assert!(
        found.is_empty(),
        "arrows that must not exist:\n{}",
        found.join("\n")
    );
}

#[test]
fn a_wrong_arrow_is_found_with_the_chain_that_makes_it() {
    let meta = metadata();
    // Each of the walls, broken once.
    let cases = [
        (
            "twin",
            "zenoh",
            "twin reaches zenoh (a pure crate): twin -> zenoh",
        ),
        (
            "laser-bus",
            "laser-kit",
            "laser-bus reaches clap (a pure crate): laser-bus -> laser-kit -> clap",
        ),
        (
            "tui",
            "bridge",
            "tui reaches bridge (the dashboard never uses the bridge): tui -> bridge",
        ),
        (
            "recordings",
            "laser",
            "recordings reaches laser (a library never reaches the binary): recordings -> laser",
        ),
    ];
    for (from, to, expected) in cases {
        let found = violations(&with_arrow(&meta, from, to));
        assert!(
            found.iter().any(|f| f == expected),
            "{from} -> {to}: expected `{expected}` among {found:#?}"
        );
    }
    // A pure core through a dependency its manifest does not declare
    // optional (the real bridge reaches tokio, but only through `app`,
    // which the first test shows is allowed).
    let found = violations(&with_arrow(&meta, "bridge", "crossterm"));
    assert!(
        found
            .iter()
            .any(|f| f == "bridge reaches crossterm (its core without `app`): bridge -> crossterm"),
        "{found:#?}"
    );
}
