//! Tidy checks of the source tree, as `#[test]`s so that `cargo test --workspace` runs them (in
//! the spirit of rust-analyzer's `xtask/src/tidy.rs`): rules a reviewer would otherwise have to
//! remember.
//!
//! * the Gaussian belief algebra (updates, predicts, set updates, aggregations) lives in
//!   `crates/belief` only;
//! * internal dependencies point one way (the table of `docs/architecture.md`, read here);
//! * every `#[ignore]`d test names the `cargo xtask` command that runs it, and the slow ones are
//!   run by `cargo xtask test --slow`.

use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    crate::project_root()
}

/// Every `.rs` file under `dir`, sorted.
fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "rs") {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

fn relative(p: &Path) -> String {
    p.strip_prefix(root()).unwrap_or(p).display().to_string()
}

/// `FactorizedTransition`'s low-level products: `M μ`, `fact(M, Σ)`, `fact(M, diag v)` and their
/// adjoints. Outside `crates/belief`, a call of one of them is a predict written by hand.
const TRANSITION_CALLS: &[&str] = &[
    ".forward_mean(",
    ".forward_cov(",
    ".forward_diag_cov(",
    ".backward_mean(",
    ".backward_cov(",
    ".backward_diag_cov(",
];

/// Shapes of the formulas once found inline in `crates/ssm/src/{filter,stream}.rs`, before
/// they moved into `mts3-belief`, matched with all whitespace removed:
const FORMULA_SHAPES: &[(&str, &str)] = &[
    // qmu = mu + su·e/(su + r): the observation gain.
    ("/(su", "an observation-update gain σu/(σu + r)"),
    // g = 1/(1 + σu S) (set update), σα = 1/(1 + Σ 1/ρ) (aggregation from N(0, 1)).
    ("1.0/(1.0+", "a set-update or aggregation gain 1/(1 + …)"),
    (
        "T::one()/(T::one()+",
        "a set-update or aggregation gain 1/(1 + …)",
    ),
    // σl⁺ = (σu σl − σs² + σl r)/(σu + r): the posterior determinant.
    ("-ss[i]*ss[i]", "the determinant σu σl − σs² of an update"),
    ("-ss*ss", "the determinant σu σl − σs² of an update"),
    // [σu | σl | σs] taken apart to compute on.
    (
        "_cov.split_at(",
        "a factorized covariance split into σu, σl, σs",
    ),
    (
        "_cov.split_at_mut(",
        "a factorized covariance split into σu, σl, σs",
    ),
    // The process noise added to each covariance row.
    (
        "chunks_exact_mut(3*m)",
        "a loop over covariance rows (noise of a predict)",
    ),
    (
        "chunks_exact(3*m)",
        "a loop over covariance rows (noise of a predict)",
    ),
    // fact(M, ·) computed from the propagation matrix outside the crate.
    (
        "propagation_matrix(",
        "fact(M, Σ) computed outside mts3-belief",
    ),
    (".diag_cov(", "fact(M, diag σ) computed outside mts3-belief"),
];

/// The violations of the one-algebra rule in the text of one file: `(line, what)`.
fn algebra_violations(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let code = line.trim_start();
        if code.starts_with("//") {
            continue;
        }
        let code = code.split(" //").next().unwrap_or(code);
        for call in TRANSITION_CALLS {
            if code.contains(call) {
                out.push((i + 1, format!("`{}` of FactorizedTransition", &call[1..])));
            }
        }
        if code.contains(".backward_") && code.contains("_input(") {
            out.push((i + 1, "a `backward_*_input` of FactorizedTransition".into()));
        }
        let squeezed: String = code.chars().filter(|c| !c.is_whitespace()).collect();
        for (shape, what) in FORMULA_SHAPES {
            if squeezed.contains(shape) {
                out.push((i + 1, (*what).into()));
            }
        }
        if (squeezed.contains("+=") && squeezed.ends_with("*inv;")) || squeezed.ends_with("+=inv;")
        {
            out.push((i + 1, "a set-update or aggregation sum Σ x/v".into()));
        }
    }
    out
}

#[test]
fn no_gaussian_algebra_outside_belief() {
    let mut bad = Vec::new();
    for dir in [
        "crates/train/src",
        "crates/ssm/src",
        "crates/baselines/src",
        "crates/run/src",
        "crates/plots/src",
        "crates/reproduce/src",
        "crates/cli/src",
        "crates/mts3/src",
    ] {
        for f in rust_files(&root().join(dir)) {
            let text = std::fs::read_to_string(&f).unwrap();
            for (line, what) in algebra_violations(&text) {
                bad.push(format!("{}:{line}: {what}", relative(&f)));
            }
        }
    }
    assert!(
        bad.is_empty(),
        "the Gaussian algebra belongs in crates/belief (call its functions instead):\n{}",
        bad.join("\n")
    );
}

#[test]
fn the_algebra_check_sees_the_formulas_it_forbids() {
    let inline = "
        let inv = 1.0 / (su[i] + r[i]);
        qsl[i] = (su[i] * sl[i] - ss[i] * ss[i] + sl[i] * r[i]) * inv;
        x.forward_mean(post.mean, prior_m, Accum::Add)?;
        a.backward_cov_input(grad_prior.cov, grad_post.cov)?;
        *ps += b * inv;
        // x.forward_cov(…) in a comment is fine
        observation_update(prior, w, r, mask, post)?;
    ";
    let lines: Vec<usize> = algebra_violations(inline).iter().map(|v| v.0).collect();
    assert_eq!(lines, [2, 3, 4, 5, 6], "{:?}", algebra_violations(inline));
}

/// One row of the dependency table: a package, the internal crates it may depend on (`None`:
/// any), and those its tests, benches and examples may add.
#[derive(Debug, PartialEq)]
struct Allowed {
    package: String,
    deps: Option<Vec<String>>,
    dev: Vec<String>,
}

/// The backticked names of a table cell (`` `mts3-nn`, `mts3-data` ``); `None` for "anything".
fn cell_names(cell: &str) -> Option<Vec<String>> {
    if cell.trim().starts_with("anything") {
        return None;
    }
    Some(
        cell.split('`')
            .skip(1)
            .step_by(2)
            .map(|n| n.to_string())
            .collect(),
    )
}

/// The dependency table of `docs/architecture.md` (the one place it is written): the rows of
/// the table whose header has the columns `package`, `may depend on` and `tests may add`.
fn dependency_table(md: &str) -> Vec<Allowed> {
    let mut cols: Option<(usize, usize, usize)> = None;
    let mut rows = Vec::new();
    for line in md.lines() {
        let line = line.trim();
        if !line.starts_with('|') {
            cols = None;
            continue;
        }
        let cells: Vec<&str> = line.trim_matches('|').split('|').map(str::trim).collect();
        let find = |word: &str| cells.iter().position(|c| c.starts_with(word));
        if let (Some(p), Some(d), Some(t)) = (
            find("package"),
            find("may depend on"),
            find("tests may add"),
        ) {
            cols = Some((p, d, t));
            continue;
        }
        let Some((p, d, t)) = cols else { continue };
        if cells.get(p).is_some_and(|c| c.starts_with("---")) {
            continue;
        }
        let (Some(pc), Some(dc), Some(tc)) = (cells.get(p), cells.get(d), cells.get(t)) else {
            continue;
        };
        let Some(package) = cell_names(pc).and_then(|n| n.into_iter().next()) else {
            continue;
        };
        rows.push(Allowed {
            package,
            deps: cell_names(dc),
            dev: cell_names(tc).unwrap_or_default(),
        });
    }
    rows
}

/// A manifest's package name and its internal dependencies as `(name, dev)`.
fn manifest_deps(text: &str) -> (String, Vec<(String, bool)>) {
    let internal = |n: &str| n.starts_with("mts3") || n == "xtask";
    let (mut name, mut deps) = (String::new(), Vec::new());
    let mut section = String::new();
    for line in text.lines() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.starts_with('[') {
            section = line.trim_matches(|c| c == '[' || c == ']').to_string();
            // `[dependencies.mts3-data]`-style tables.
            for kind in ["dependencies.", "dev-dependencies.", "build-dependencies."] {
                if let Some(pos) = section.find(kind) {
                    let dep = &section[pos + kind.len()..];
                    if internal(dep) {
                        deps.push((dep.to_string(), kind.starts_with("dev")));
                    }
                }
            }
            continue;
        }
        let Some((key, value)) = line.split_once('=') else {
            continue;
        };
        let key = key.trim();
        if section == "package" && key == "name" {
            name = value.trim().trim_matches('"').to_string();
        }
        if section.ends_with("dependencies") {
            let dep = key.split('.').next().unwrap_or(key).trim_matches('"');
            if internal(dep) {
                deps.push((dep.to_string(), section.ends_with("dev-dependencies")));
            }
        }
    }
    (name, deps)
}

#[test]
fn internal_dependencies_point_one_way() {
    let mut manifests: Vec<PathBuf> = std::fs::read_dir(root().join("crates"))
        .unwrap()
        .flatten()
        .map(|e| e.path().join("Cargo.toml"))
        .filter(|p| p.is_file())
        .collect();
    manifests.push(root().join("xtask/Cargo.toml"));
    manifests.sort();
    let table =
        dependency_table(&std::fs::read_to_string(root().join("docs/architecture.md")).unwrap());
    assert!(
        table.len() >= manifests.len(),
        "docs/architecture.md: no dependency table read ({table:?})"
    );
    let mut bad = Vec::new();
    for path in &manifests {
        let (name, deps) = manifest_deps(&std::fs::read_to_string(path).unwrap());
        let Some(row) = table.iter().find(|r| r.package == name) else {
            bad.push(format!(
                "{}: crate `{name}` is not in the dependency table: add a row to the table of \
                 docs/architecture.md with the internal crates it may use",
                relative(path)
            ));
            continue;
        };
        let Some(allowed) = &row.deps else { continue };
        for (dep, dev) in deps {
            let ok = allowed.contains(&dep) || (dev && row.dev.contains(&dep));
            if !ok {
                bad.push(format!(
                    "{}: `{name}` may not depend on `{dep}`{} (allowed: {allowed:?})",
                    relative(path),
                    if dev { " (dev)" } else { "" }
                ));
            }
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

#[test]
fn the_table_reader_reads_every_column() {
    let md = "text\n\n| crate | package | what | may depend on (internal) | tests may add |\n\
              |---|---|---|---|---|\n\
              | `crates/a` | `mts3-a` | x | nothing | `mts3-sim` |\n\
              | `crates/b` | `mts3-b` | y | `mts3-a`, `mts3-nn` (faer) | nothing |\n\
              | `xtask` | `xtask` | z | anything | anything |\n\nmore\n| a | b |\n| `c` | `d` |\n";
    let want = [
        ("mts3-a", Some(vec![]), vec!["mts3-sim"]),
        ("mts3-b", Some(vec!["mts3-a", "mts3-nn"]), vec![]),
        ("xtask", None, vec![]),
    ]
    .map(|(p, d, t)| Allowed {
        package: p.to_string(),
        deps: d.map(|d| d.into_iter().map(String::from).collect()),
        dev: t.into_iter().map(String::from).collect(),
    });
    assert_eq!(dependency_table(md), want);
}

#[test]
fn the_manifest_reader_finds_every_form() {
    let (name, deps) = manifest_deps(
        "[package]\nname = \"mts3-x\"\n[dependencies]\nmts3-belief.workspace = true\n\
         faer = \"1\"\nmts3-nn = { path = \"../nn\" }\n[dev-dependencies]\nmts3-sim.workspace = true\n\
         [dependencies.mts3-data]\npath = \"../data\"\n",
    );
    assert_eq!(name, "mts3-x");
    let want = [
        ("mts3-belief", false),
        ("mts3-nn", false),
        ("mts3-sim", true),
        ("mts3-data", false),
    ];
    assert_eq!(deps, want.map(|(n, d)| (n.to_string(), d)));
}

#[test]
fn ignored_tests_name_the_command_that_runs_them() {
    let mut bad = Vec::new();
    let mut slow_found = Vec::new();
    for f in rust_files(&root().join("crates")) {
        let text = std::fs::read_to_string(&f).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        for (i, line) in lines.iter().enumerate() {
            let l = line.trim();
            if !l.starts_with("#[ignore") {
                continue;
            }
            let at = format!("{}:{}", relative(&f), i + 1);
            if !l.contains("cargo xtask") {
                bad.push(format!(
                    "{at}: `{l}` must name the `cargo xtask` command that runs the test"
                ));
            }
            if l.contains("cargo xtask test --slow") {
                // The test function follows its attributes.
                let name = lines[i + 1..]
                    .iter()
                    .find_map(|l| l.trim().strip_prefix("fn "))
                    .and_then(|l| l.split('(').next())
                    .unwrap_or("?");
                let listed = crate::test::SLOW
                    .iter()
                    .any(|t| t.name == name && f.ends_with(format!("tests/{}.rs", t.target)));
                if !listed {
                    bad.push(format!(
                        "{at}: `{name}` is not in SLOW in xtask/src/test.rs, so \
                         `cargo xtask test --slow` does not run it"
                    ));
                }
                slow_found.push(name.to_string());
            }
        }
    }
    for t in crate::test::SLOW {
        if !slow_found.iter().any(|n| n == t.name) {
            bad.push(format!(
                "xtask/src/test.rs lists `{}`, which no `#[ignore = \"… cargo xtask test --slow …\"]` \
                 test is called",
                t.name
            ));
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}

/// With `autotests = false` a test file runs only if a test binary declares it: every
/// `tests/NAME.rs` (and `tests/NAME/mod.rs`) of a crate is a `[[test]]` root or a `mod NAME;`
/// of one, so a new test file cannot be silently left out of `cargo test`.
#[test]
fn every_test_file_is_in_a_test_binary() {
    let mut bad = Vec::new();
    for entry in std::fs::read_dir(root().join("crates")).unwrap().flatten() {
        let (manifest, tests) = (entry.path().join("Cargo.toml"), entry.path().join("tests"));
        let Ok(text) = std::fs::read_to_string(&manifest) else {
            continue;
        };
        if !text.contains("autotests = false") || !tests.is_dir() {
            continue;
        }
        let roots: Vec<String> = text
            .lines()
            .filter_map(|l| l.trim().strip_prefix("path = \"tests/"))
            .map(|p| p.trim_end_matches('"').to_string())
            .collect();
        let declared: String = roots
            .iter()
            .filter_map(|r| std::fs::read_to_string(tests.join(r)).ok())
            .collect();
        for f in std::fs::read_dir(&tests).unwrap().flatten() {
            let p = f.path();
            let name = if p.is_dir() && p.join("mod.rs").is_file() {
                f.file_name().to_string_lossy().into_owned()
            } else if p.extension().is_some_and(|x| x == "rs") {
                let file = f.file_name().to_string_lossy().into_owned();
                if roots.contains(&file) {
                    continue;
                }
                file.trim_end_matches(".rs").to_string()
            } else {
                continue;
            };
            let listed = declared.lines().any(|l| l.trim() == format!("mod {name};"));
            if !listed {
                bad.push(format!(
                    "{}: not declared by any test binary (add `mod {name};` to a `[[test]]` root)",
                    relative(&p)
                ));
            }
        }
    }
    assert!(bad.is_empty(), "{}", bad.join("\n"));
}
