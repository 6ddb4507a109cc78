//! Dependencies point one way: protocol and numerics at the bottom, the server on top, the
//! frontend beside it knowing no decoders. An upward or sideways edge fails here.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test code

use std::collections::{BTreeMap, BTreeSet};

/// Which workspace crates each may depend on (normal and build dependencies).
const ALLOWED: &[(&str, &[&str])] = &[
    ("noir-protocol", &[]),
    // Test support, a dev-dependency only: the one way a test skips.
    ("noir-testkit", &[]),
    ("noir-decode", &[]),
    ("noir-bddl", &[]),
    ("noir-robot", &["noir-bddl"]),
    ("noir-session", &[]),
    ("noir-stimulus", &["noir-protocol"]),
    ("noir-frontend", &["noir-protocol", "noir-stimulus"]),
    // The ROS backend: impure (tokio, sockets), above the skill library only.
    ("noir-ros", &["noir-robot"]),
    // ONNX Runtime and images, shared by perception and learning; knows no NOIR crate.
    ("noir-onnx", &[]),
    // Learning: encoders over noir-onnx, the retrieval model; below the server's session.
    ("noir-learn", &["noir-onnx"]),
    (
        "noir-server",
        &[
            "noir-protocol",
            "noir-decode",
            "noir-stimulus",
            "noir-bddl",
            "noir-robot",
            "noir-ros",
            "noir-session",
            "noir-onnx",
            "noir-learn",
        ],
    ),
    (
        "noir-e2e",
        &[
            "noir-protocol",
            "noir-server",
            "noir-stimulus",
            "noir-frontend",
            "noir-robot",
            "noir-ros",
        ],
    ),
];

/// Crates that must stay pure: no async runtime, no web server, no browser bindings.
const PURE: &[&str] = &[
    "noir-protocol",
    "noir-decode",
    "noir-bddl",
    "noir-stimulus",
    "noir-robot",
    "noir-session",
];
const IMPURE_DEPS: &[&str] = &["tokio", "axum", "hyper", "web-sys", "wasm-bindgen", "mio"];

#[test]
fn workspace_dependencies_point_down() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = std::process::Command::new(cargo)
        .args([
            "metadata",
            "--format-version",
            "1",
            "--no-deps",
            "--offline",
        ])
        .current_dir(noir_e2e::workspace_root())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let mut deps: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for pkg in meta["packages"].as_array().unwrap() {
        let name = pkg["name"].as_str().unwrap().to_owned();
        let set = deps.entry(name).or_default();
        for d in pkg["dependencies"].as_array().unwrap() {
            if d["kind"].as_str() != Some("dev") {
                set.insert(d["name"].as_str().unwrap().to_owned());
            }
        }
    }
    let members: BTreeSet<&str> = ALLOWED.iter().map(|(n, _)| *n).collect();
    assert_eq!(
        members,
        deps.keys().map(String::as_str).collect(),
        "a crate is missing from ALLOWED"
    );
    for (name, allowed) in ALLOWED {
        for d in &deps[*name] {
            if d.starts_with("noir-") {
                assert!(
                    allowed.contains(&d.as_str()),
                    "{name} may not depend on {d}"
                );
            }
        }
    }
    for name in PURE {
        for d in &deps[*name] {
            assert!(
                !IMPURE_DEPS.contains(&d.as_str()),
                "{name} must stay pure but depends on {d}"
            );
        }
    }
}
