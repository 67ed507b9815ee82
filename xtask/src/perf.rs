//! `cargo xtask perf-table`: turns criterion's results into the markdown tables of
//! docs/PERFORMANCE.md.
//!
//! Reads every `new/benchmark.json` + `new/estimates.json` under `<target>/criterion`, uses the
//! median (robust on a noisy machine) and the benchmark's throughput, which our benches set to
//! their FLOP count, and relates each rate to the `peak/matmul_f32_512` benchmark of the same run.

use std::path::{Path, PathBuf};

#[derive(Debug)]
struct Row {
    id: String,
    median_ns: f64,
    flops: Option<f64>,
}

fn collect(dir: &Path, rows: &mut Vec<Row>) -> Result<(), Box<dyn std::error::Error>> {
    for entry in std::fs::read_dir(dir)? {
        let path = entry?.path();
        if !path.is_dir() {
            continue;
        }
        if path.file_name().is_some_and(|n| n == "new") {
            let bench = path.join("benchmark.json");
            let est = path.join("estimates.json");
            if bench.is_file() && est.is_file() {
                let b: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&bench)?)?;
                let e: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&est)?)?;
                let id = b["full_id"].as_str().unwrap_or_default().to_string();
                let median_ns = e["median"]["point_estimate"]
                    .as_f64()
                    .ok_or_else(|| format!("{}: no median", est.display()))?;
                let flops = b["throughput"]["Elements"].as_f64();
                rows.push(Row {
                    id,
                    median_ns,
                    flops,
                });
            }
        } else if path
            .file_name()
            .is_none_or(|n| n != "base" && n != "report")
        {
            collect(&path, rows)?;
        }
    }
    Ok(())
}

fn human_time(ns: f64) -> String {
    if ns < 1e3 {
        format!("{ns:.0} ns")
    } else if ns < 1e6 {
        format!("{:.2} µs", ns / 1e3)
    } else if ns < 1e9 {
        format!("{:.2} ms", ns / 1e6)
    } else {
        format!("{:.2} s", ns / 1e9)
    }
}

pub(crate) fn run(target: &Path, prefix: &str) -> Result<(), Box<dyn std::error::Error>> {
    let dir: PathBuf = target.join("criterion");
    if !dir.is_dir() {
        return Err(format!(
            "no criterion results in {} (run the benches first)",
            dir.display()
        )
        .into());
    }
    let mut rows = Vec::new();
    collect(&dir, &mut rows)?;
    rows.sort_by(|a, b| a.id.cmp(&b.id));
    let peak = rows
        .iter()
        .find(|r| r.id == "peak/matmul_f32_512")
        .and_then(|r| r.flops.map(|f| f / r.median_ns));
    match peak {
        Some(p) => println!("f32 matmul peak (faer, 512³, one thread): {p:.1} GFLOP/s\n"),
        None => println!("(no peak/matmul_f32_512 result: run the mts3-belief benches for it)\n"),
    }
    println!("| benchmark | median time | GFLOP/s | % of peak |");
    println!("|---|---:|---:|---:|");
    for r in rows.iter().filter(|r| r.id.starts_with(prefix)) {
        let rate = r.flops.map(|f| f / r.median_ns);
        let rate_s = rate.map_or("–".into(), |g| format!("{g:.2}"));
        let frac = match (rate, peak) {
            (Some(g), Some(p)) => format!("{:.1} %", 100.0 * g / p),
            _ => "–".into(),
        };
        println!(
            "| `{}` | {} | {rate_s} | {frac} |",
            r.id,
            human_time(r.median_ns)
        );
    }
    Ok(())
}
