//! The `slamdoom` binary against the real engine.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_slamdoom"))
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("slamdoom-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("tmp dir");
    d
}

/// (pid, ppid, pgrp) of every live process.
fn procs() -> Vec<(u32, u32, u32)> {
    let mut v = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Some(pid) = e.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else { continue };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { continue };
        let Some((_, rest)) = stat.rsplit_once(')') else { continue };
        let f: Vec<&str> = rest.split_whitespace().collect();
        if f.len() > 2
            && f[0] != "Z"
            && let (Ok(pp), Ok(pg)) = (f[1].parse(), f[2].parse())
        {
            v.push((pid, pp, pg));
        }
    }
    v
}

#[test]
fn play_records_a_gif_and_prints_stats() {
    let d = tmp("play");
    let gif = d.join("ep.gif");
    let out = bin()
        .args(["play", "--policy", "random", "--episodes", "1", "--max-steps", "30", "--record"])
        .arg(&gif)
        .output()
        .expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("episode 0: reward"));
    let bytes = std::fs::read(&gif).expect("gif written");
    assert!(bytes.starts_with(b"GIF89a") && bytes.len() > 10_000, "{} bytes", bytes.len());
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn bench_detector_counts_the_network_and_times_it_beside_pytorch() {
    let args = ["bench", "detector", "--iters", "1", "--rounds", "1", "--json"];
    let out = bin().args(args).output().expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let f = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
    let layers = j["layers"].as_array().expect("layers");
    assert_eq!(layers.len() as f64, f(&j["convolutions"]));
    // The layers add up to the pass, and the flip test is two passes.
    let sum: f64 = layers.iter().map(|l| f(&l["mmacs"])).sum();
    let pass = f(&j["mmacs_per_pass"]);
    assert!((sum - pass).abs() < 0.01 * layers.len() as f64, "{sum} vs {pass}");
    assert_eq!(j["flip_test"], true);
    assert!((f(&j["mmacs_per_detection"]) - 2.0 * pass).abs() < 0.01);
    // The default network at 224x168: about half a billion multiply-adds.
    assert!((400.0..800.0).contains(&pass), "{pass}");
    for key in [&j["network_ms"]["flip_pair"], &j["pytorch_convs_ms"]["flip_pair"], &j["training"]["network_step_ms"]] {
        assert!(f(key) > 0.0 && f(key).is_finite(), "{j}");
    }
    let rate = f(&j["gmacs_per_s"]);
    assert!(
        rate > 0.0 && (f(&j["mmacs_per_detection"]) / 1e3 / rate * 1e3 - f(&j["network_ms"]["flip_pair"])).abs() < 0.01
    );
    assert!(j["cpu_capability"].is_string());
}

#[test]
fn a_wrong_config_key_is_a_clear_error() {
    let d = tmp("cfg");
    let cfg = d.join("bad.toml");
    std::fs::write(&cfg, "name = 'x'\n[train]\ntotal_stepz = 10\n").expect("write");
    let out = bin().args(["train", "--config"]).arg(&cfg).arg("--out").arg(d.join("run")).output().expect("runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("total_stepz"), "{err}");
    assert!(!d.join("run").join("state.json").exists(), "nothing written for a bad config");
    let out = bin().args(["eval", "--run"]).arg(d.join("missing")).output().expect("runs");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a run directory"));
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn killing_the_parent_with_sigkill_leaves_no_engine_behind() {
    let mut child = bin()
        .args(["play", "--policy", "random", "--episodes", "1000", "--god"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    let parent = child.id();
    // Wait for its worker (a direct child) and the engine (the worker's child).
    let deadline = Instant::now() + Duration::from_secs(30);
    let group = loop {
        let ps = procs();
        if let Some(&(w, _, pg)) = ps.iter().find(|p| p.1 == parent)
            && ps.iter().any(|p| p.1 == w)
        {
            break pg;
        }
        assert!(Instant::now() < deadline, "no worker and engine appeared");
        std::thread::sleep(Duration::from_millis(100));
    };
    std::thread::sleep(Duration::from_millis(500));
    unsafe { libc::kill(parent as i32, libc::SIGKILL) };
    let _ = child.wait();
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        let left: Vec<_> = procs().into_iter().filter(|p| p.2 == group).collect();
        if left.is_empty() {
            break;
        }
        assert!(Instant::now() < deadline, "engine processes survived their owner: {left:?}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// A training config on `basic` small enough for a test, in `dir/tiny.toml`.
fn tiny_basic_config(
    dir: &std::path::Path,
    total_steps: u64,
    checkpoint_every: u64,
    eval_games: u32,
) -> std::path::PathBuf {
    let cfg = dir.join("tiny.toml");
    std::fs::write(
        &cfg,
        format!(
            "name = 'tiny'\n[env]\nscenario = 'basic'\nactions = 'all-buttons'\nreward = 'engine'\n\
             [replay]\ncapacity = 2000\n[train]\ntotal_steps = {total_steps}\nlearning_starts = 200\n\
             eval_every = 0\neval_episodes = {eval_games}\ncheckpoint_every = {checkpoint_every}\nworkers = 2\n\
             [learner]\ntarget_update_steps = 200\n"
        ),
    )
    .expect("write");
    cfg
}

#[test]
fn train_checkpoints_resumes_and_evaluates() {
    let d = tmp("train");
    let cfg = tiny_basic_config(&d, 400, 200, 2);
    let run = d.join("run");
    let out = bin().args(["train", "--config"]).arg(&cfg).arg("--out").arg(&run).output().expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for f in ["model.safetensors", "state.json", "config.toml", "train.csv", "episodes.csv", "eval.json", "episode.gif"]
    {
        assert!(run.join(f).exists(), "{f} missing");
    }
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("state.json")).expect("state")).expect("json");
    assert_eq!(state["step"], 400);
    assert!(state["updates"].as_u64().expect("updates") > 0);
    // The checkpoint holds the weights and the replay memory it names, and
    // nothing of the earlier checkpoint at step 200.
    let ck = run.join("checkpoint");
    assert_eq!(state["model_file"], "model-400.safetensors");
    let mut named: Vec<String> = state["replay"]["chunks"]
        .as_array()
        .expect("replay chunks")
        .iter()
        .filter_map(|c| c.as_str().map(str::to_owned))
        .collect();
    assert!(!named.is_empty());
    named.push("model-400.safetensors".into());
    let mut files: Vec<String> = std::fs::read_dir(&ck)
        .expect("checkpoint dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    named.sort();
    assert_eq!(files, named);
    // A second run into the same directory without --resume is refused.
    let out = bin().args(["train", "--config"]).arg(&cfg).arg("--out").arg(&run).output().expect("runs");
    assert!(!out.status.success());
    // --resume continues to a larger budget from the checkpoint.
    let out = bin()
        .args(["train", "--resume", "--steps", "600", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&run)
        .output()
        .expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("replay memory restored"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("state.json")).expect("state")).expect("json");
    assert_eq!(state["step"], 600);
    let out = bin().args(["eval", "--episodes", "2", "--json", "--run"]).arg(&run).output().expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rep: serde_json::Value = serde_json::from_slice(&out.stdout).expect("eval json");
    assert_eq!(rep["episodes"], 2);
    assert_eq!(rep["per_episode"].as_array().map(Vec::len), Some(2));
    // The exported agent (f16 online weights + config) evaluates like the run.
    let agent = d.join("agent");
    let out = bin().args(["export", "--run"]).arg(&run).arg("--out").arg(&agent).output().expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (small, full) = (
        std::fs::metadata(agent.join("model.safetensors")).expect("agent weights").len(),
        std::fs::metadata(run.join("model.safetensors")).expect("run weights").len(),
    );
    assert!(small * 5 < full, "{small} vs {full} bytes");
    let out = bin().args(["eval", "--episodes", "2", "--json", "--run"]).arg(&agent).output().expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let again: serde_json::Value = serde_json::from_slice(&out.stdout).expect("eval json");
    assert_eq!(again["episodes"], 2);
    // `compare` plays the run, the exported agent and random play on the
    // same games.
    let cmp = d.join("compare");
    let out = bin()
        .args(["compare", "--random", "--episodes", "2", "--runs"])
        .arg(&run)
        .arg(&agent)
        .arg("--out")
        .arg(&cmp)
        .output()
        .expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let entries: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(cmp.join("compare.json")).expect("compare.json")).expect("json");
    let rows: Vec<&str> = entries.as_array().expect("list").iter().filter_map(|e| e["row"].as_str()).collect();
    assert_eq!(rows, ["random", "tiny", "tiny"]);
    assert_eq!(entries[1]["trained_steps"], 600);
    assert!(cmp.join("compare.png").exists() && cmp.join("compare.md").exists());
    let _ = std::fs::remove_dir_all(d);
}

/// A run killed with SIGKILL between checkpoints resumes from the last one
/// with its replay memory, its logs cut back to it, and finishes.
#[test]
fn a_run_killed_mid_training_resumes_from_its_last_checkpoint() {
    let d = tmp("kill9");
    let cfg = tiny_basic_config(&d, 1400, 400, 1);
    let run = d.join("run");
    let mut child = bin()
        .args(["train", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(&run)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    let step = |run: &std::path::Path| -> u64 {
        std::fs::read_to_string(run.join("state.json"))
            .ok()
            .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok())
            .and_then(|v| v["step"].as_u64())
            .unwrap_or(0)
    };
    let deadline = Instant::now() + Duration::from_secs(300);
    while step(&run) < 400 {
        assert!(Instant::now() < deadline, "no checkpoint within 300 s");
        assert!(child.try_wait().expect("wait").is_none(), "training ended early");
        std::thread::sleep(Duration::from_millis(50));
    }
    unsafe { libc::kill(child.id() as i32, libc::SIGKILL) };
    let _ = child.wait();
    let at = step(&run);
    assert!(at < 1400, "killed after the end");
    let out = bin().args(["train", "--resume", "--config"]).arg(&cfg).arg("--out").arg(&run).output().expect("runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("replay memory restored"), "{err}");
    assert_eq!(step(&run), 1400);
    // train.csv has one row per 1,000 steps logged, none repeated.
    let csv = std::fs::read_to_string(run.join("train.csv")).expect("train.csv");
    let steps: Vec<u64> = csv.lines().skip(1).filter_map(|l| l.split(',').next()?.parse().ok()).collect();
    assert!(steps.windows(2).all(|w| w[0] < w[1]), "{steps:?}");
    assert!(csv.lines().next().is_some_and(|h| h.ends_with("rss_mib,engine_restarts")));
    let _ = std::fs::remove_dir_all(d);
}

/// `slamdoom table` on a tiny budget: trains and evaluates the rows it has
/// configs for, lists the others as not run, writes the table's files, and
/// skips finished runs when run again.
#[test]
fn table_trains_evaluates_and_writes_the_table() {
    let d = tmp("table");
    let configs = d.join("configs");
    std::fs::create_dir_all(&configs).expect("dir");
    std::fs::write(configs.join("random.toml"), "name = 'random'\n").expect("write");
    std::fs::write(
        configs.join("baseline.toml"),
        "name = 'baseline'\n[replay]\ncapacity = 2000\n[train]\ntotal_steps = 600\nlearning_starts = 100\n\
         eps_decay_steps = 300\neval_every = 0\neval_episodes = 1\ncheckpoint_every = 300\n\
         [learner]\ntarget_update_steps = 200\n",
    )
    .expect("write");
    let (runs, out) = (d.join("runs"), d.join("table"));
    let table = || {
        bin()
            .args(["table", "--rows", "random,baseline", "--budget", "600", "--games", "2", "--configs"])
            .arg(&configs)
            .arg("--runs-dir")
            .arg(&runs)
            .arg("--out")
            .arg(&out)
            .output()
            .expect("runs")
    };
    let o = table();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("baseline seed 1: training"), "{err}");
    let csv = std::fs::read_to_string(out.join("table.csv")).expect("table.csv");
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some(
            "row,paper_reward,reward_mean,reward_ci_low,reward_ci_high,steps_lived_mean,kills_mean,budget,seeds,games"
        )
    );
    let row = |name: &str| csv.lines().find(|l| l.starts_with(&format!("{name},"))).map(|l| l.split(',').count());
    for (name, cells) in [("random", 10), ("baseline", 10), ("osm", 10), ("rsm", 10)] {
        assert_eq!(row(name), Some(cells), "{name} in {csv}");
    }
    assert!(csv.contains("\nosm,9.50,,,,,,,,\n"), "{csv}");
    let baseline = csv.lines().find(|l| l.starts_with("baseline,")).expect("baseline");
    assert!(baseline.ends_with(",600,1,2"), "{baseline}");
    let random = csv.lines().find(|l| l.starts_with("random,")).expect("random");
    assert!(random.ends_with(",0,1,2"), "{random}");
    let md = std::fs::read_to_string(out.join("table.md")).expect("table.md");
    assert!(md.contains("| rsm | 6.91 | not run |"), "{md}");
    for f in ["table.png", "curves-reward.png", "curves-length.png"] {
        assert!(std::fs::metadata(out.join(f)).is_ok_and(|m| m.len() > 1000), "{f} missing");
    }
    // Again: nothing to train, the same table.
    let o = table();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(!err.contains("training"), "{err}");
    assert_eq!(std::fs::read_to_string(out.join("table.csv")).expect("csv"), csv);
    let _ = std::fs::remove_dir_all(d);
}

/// The detector commands end to end on a tiny dataset: dataset, train,
/// eval --json --vis; and their clear errors on missing inputs.
#[test]
fn detect_dataset_train_eval() {
    let d = tmp("detect");
    let (data, model) = (d.join("data"), d.join("model"));
    let run = |args: &[&str]| bin().args(args).output().expect("runs");
    let s = |p: &std::path::Path| p.to_str().expect("utf-8 path").to_owned();
    // Missing dataset and missing checkpoint: clear errors.
    let out = run(&["detect", "eval", "--data", &s(&data), "--model", &s(&model)]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a dataset"), "{}", String::from_utf8_lossy(&out.stderr));
    let out =
        run(&["detect", "dataset", "--episodes", "2", "--max-steps", "60", "--val-every", "2", "--out", &s(&data)]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = run(&["detect", "eval", "--data", &s(&data), "--model", &s(&model)]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no detector"), "{}", String::from_utf8_lossy(&out.stderr));
    // A short second stage (6,000 iterations by default).
    let args = ["--iterations", "20", "--batch", "4", "--roi-iterations", "150"];
    let out = run(&[&["detect", "train", "--data", &s(&data), "--out", &s(&model)], &args[..]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let (vis, dump) = (d.join("vis.png"), d.join("dets.jsonl"));
    let out = run(&[
        "detect",
        "eval",
        "--data",
        &s(&data),
        "--model",
        &s(&model),
        "--json",
        "--all",
        "--vis",
        &s(&vis),
        "--dump",
        &s(&dump),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rep: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON report");
    for k in ["map50", "ap50", "infer_ms", "images", "positives"] {
        assert!(rep.get(k).is_some(), "{k} missing from {rep}");
    }
    assert_eq!(rep["split"], "all");
    // The second stage trained as asked; its default decoding is Soft-NMS
    // at sigma 0.3 (0.5 without one).
    assert_eq!(rep["roi_iterations"].as_u64(), Some(150), "{rep}");
    let sigma = rep["nms"]["soft_sigma"].as_f64().map(|s| (s * 1e6).round() / 1e6);
    assert_eq!((sigma, rep["flip_test"].as_bool()), (Some(0.3), Some(true)), "{rep}");
    // The default network reads the depth buffer (the dataset stores it).
    assert_eq!(rep["depth"].as_bool(), Some(true), "{rep}");
    let lines = std::fs::read_to_string(&dump).expect("dump written");
    assert_eq!(Some(lines.lines().count() as u64), rep["images"].as_u64());
    for l in lines.lines() {
        let v: serde_json::Value = serde_json::from_str(l).expect("a JSON line");
        assert!(v["frame"].is_string() && v["detections"].is_array(), "{v}");
    }
    // Another detection size: reported in the JSON; one that does not fit
    // the network is a clear error.
    let out =
        run(&["detect", "eval", "--data", &s(&data), "--model", &s(&model), "--json", "--all", "--input", "224x168"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rep: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON report");
    assert_eq!(rep["input"], serde_json::json!([224, 168]), "{rep}");
    // The training frames, all and every second one: said in the JSON.
    let train_eval = |extra: &[&str]| {
        let out = run(
            &[&["detect", "eval", "--data", &s(&data), "--model", &s(&model), "--json", "--train"], extra].concat()
        );
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice::<serde_json::Value>(&out.stdout).expect("JSON report")
    };
    let (whole, half) = (train_eval(&[]), train_eval(&["--every", "2"]));
    assert_eq!(
        (whole["split"].as_str(), half["split"].as_str(), half["every"].as_u64()),
        (Some("train"), Some("train"), Some(2))
    );
    let n = whole["images"].as_u64().expect("images");
    assert!(n >= 2, "{whole}");
    assert_eq!(half["images"].as_u64(), Some(n.div_ceil(2)), "{half}");
    let out = run(&["detect", "eval", "--data", &s(&data), "--model", &s(&model), "--train", "--all"]);
    assert!(!out.status.success(), "--train and --all conflict");
    let out = run(&["detect", "eval", "--data", &s(&data), "--model", &s(&model), "--input", "100x75"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("does not fit"), "{}", String::from_utf8_lossy(&out.stderr));
    let out = run(&["detect", "eval", "--data", &s(&data), "--model", &s(&model), "--nms", "2"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--nms"), "{}", String::from_utf8_lossy(&out.stderr));
    let out = run(&["detect", "eval", "--data", &s(&data), "--model", &s(&model), "--soft-nms", "0"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--soft-nms"), "{}", String::from_utf8_lossy(&out.stderr));
    let out = run(&["detect", "eval", "--data", &s(&data), "--model", &s(&model), "--json", "--all", "--nms", "0.5"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rep: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON report");
    assert_eq!(rep["nms"].as_f64(), Some(0.5), "greedy NMS on request: {rep}");
    // Tuning the decoding per class: a dry run reports and leaves the
    // checkpoint as it was, a run writes the choice, which eval then uses;
    // a grid that cannot be tried is a clear error.
    let tune = |extra: &[&str]| run(&[&["detect", "tune", "--data", &s(&data), "--model", &s(&model)], extra].concat());
    let meta = || std::fs::read_to_string(model.join("detector.json")).expect("detector.json");
    let before = meta();
    let out = tune(&["--json", "--dry-run", "--sigmas", "0.3,0.5", "--powers", "0,0.5", "--offsets", "2"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rep: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON report");
    assert_eq!(rep["grid"].as_array().map(Vec::len), Some(6), "{rep}");
    assert_eq!(rep["chosen"].as_object().map(|o| o.len()), Some(5), "{rep}");
    assert_eq!(meta(), before, "a dry run writes nothing");
    let out = tune(&["--sigmas", "0.3,0.5", "--powers", "0,0.5", "--offsets", "2"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let eval = run(&["detect", "eval", "--data", &s(&data), "--model", &s(&model), "--json", "--all"]);
    let rep: serde_json::Value = serde_json::from_slice(&eval.stdout).expect("JSON report");
    assert_eq!(rep["tuned_decoding"].as_bool(), Some(true), "{rep}");
    let out = tune(&["--sigmas", "0"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("sigma"), "{}", String::from_utf8_lossy(&out.stderr));
    // An ensemble test (the checkpoint as its own partner), pooled and by
    // a vote, says so in the JSON; the grid tuned on an ensemble's
    // candidates is refused unless a dry run, writing nothing.
    let ens = |extra: &[&str]| {
        let args = ["detect", "eval", "--data", &s(&data), "--model", &s(&model), "--json", "--all", "--ensemble"];
        run(&[&args[..], &[&s(&model)], extra].concat())
    };
    for (extra, vote) in [(&[][..], None), (&["--vote", "0.55"][..], Some(0.55))] {
        let out = ens(extra);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let rep: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON report");
        assert_eq!(rep["ensemble"].as_array().map(Vec::len), Some(1), "{rep}");
        assert_eq!(rep["vote_iou"].as_f64().map(|v| (v * 100.0).round() / 100.0), vote, "{rep}");
    }
    let before = meta();
    let out = tune(&["--sigmas", "0.3", "--ensemble", &s(&model)]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--dry-run"), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(meta(), before, "a refused tune writes nothing");
    // Settings from a TOML file, a flag on top (RGB only): trains,
    // evaluates and says so; an unknown key in the file (a removed option
    // too) is refused with a clear error, before any training.
    let model2 = d.join("model2");
    let (good, bad) = (d.join("train.toml"), d.join("bad.toml"));
    std::fs::write(&good, "iterations = 10\nbatch = 4\nroi_iterations = 50\n").expect("write");
    std::fs::write(&bad, "iterations = 10\nseg_weight = 1.0\n").expect("write");
    let train = |cfg: &std::path::Path, out: &std::path::Path| {
        run(&["detect", "train", "--data", &s(&data), "--config", &s(cfg), "--no-depth", "--out", &s(out)])
    };
    let out = train(&good, &model2);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = run(&["detect", "eval", "--data", &s(&data), "--model", &s(&model2), "--json", "--all"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rep: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON report");
    assert_eq!(
        (rep["iterations"].as_u64(), rep["roi_iterations"].as_u64(), rep["depth"].as_bool()),
        (Some(10), Some(50), Some(false)),
        "{rep}"
    );
    let out = train(&bad, &d.join("model3"));
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unknown field `seg_weight`") && err.contains("bad.toml"), "{err}");
    assert!(!d.join("model3").exists(), "nothing trained");
    let png = std::fs::read(&vis).expect("vis written");
    assert!(png.starts_with(b"\x89PNG"), "not a PNG");
    let _ = std::fs::remove_dir_all(d);
}

/// `studies/detect_errors.py` on one hand-made frame with known answers:
/// two objects of class 0 and one of class 1; detections: one exact, one
/// misplaced (IoU 0.4), one of the wrong class, one on the background.
#[test]
fn detect_errors_script_gives_known_answers() {
    let d = tmp("errors");
    let b = |x0: f64, y0: f64, x1: f64, y1: f64| serde_json::json!({"x0": x0, "y0": y0, "x1": x1, "y1": y1});
    let obj = |class: u32, bbox| serde_json::json!({"class": class, "bbox": bbox, "pixels": 100, "difficult": false});
    let frame = serde_json::json!({"split": "val", "seed": 1, "step": 0, "frame": "frames/f0.png", "mask": "masks/f0.png",
        "boxes": [obj(0, b(0.0, 0.0, 10.0, 10.0)), obj(0, b(20.0, 0.0, 30.0, 10.0)), obj(1, b(50.0, 0.0, 60.0, 10.0))]});
    std::fs::write(d.join("index.jsonl"), format!("{frame}\n")).expect("index written");
    let det = |class: u32, score: f64, bbox| serde_json::json!({"class": class, "score": score, "bbox": bbox});
    let dump = serde_json::json!({"frame": "frames/f0.png", "detections": [
        det(0, 0.9, b(0.0, 0.0, 10.0, 10.0)),
        det(0, 0.8, b(20.0, 0.0, 45.0, 10.0)),
        det(0, 0.7, b(50.0, 0.0, 60.0, 10.0)),
        det(1, 0.6, b(100.0, 100.0, 110.0, 110.0)),
    ]});
    std::fs::write(d.join("dump.jsonl"), format!("{dump}\n")).expect("dump written");
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../studies/detect_errors.py");
    let out = Command::new("python3").arg(&script).arg(d.join("dump.jsonl")).arg(&d).output().expect("python3 runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON report");
    // Class 0: one of two found (AP 0.5); class 1: none (AP 0); the other
    // classes have no objects and do not count.
    let map = |k: &str| r[k]["map50"].as_f64().expect("map50");
    assert_eq!(map("as_is"), 0.25, "{r}");
    assert_eq!((r["as_is"]["ap50"]["monster"].as_f64(), r["as_is"]["ap50"]["other"].as_f64()), (Some(0.5), None));
    // The misplaced box put right: class 0 complete.
    assert_eq!(map("fix_localisation"), 0.5, "{r}");
    // The wrong class put right: class 1's object found first, class 0 as is.
    assert_eq!(map("fix_classification"), 0.75, "{r}");
    // Without the background box class 1 has no detection at all.
    assert_eq!(map("remove_background"), 0.25, "{r}");
    assert_eq!(map("fix_both"), 1.0, "{r}");
    // The misplaced box spans its object and the class-1 object beside it.
    let m = &r["localisation_misses_at_0.3"];
    assert_eq!(
        (m["merge_other"].as_u64(), m["merge_same"].as_u64(), m["shifted"].as_u64()),
        (Some(1), Some(0), Some(0))
    );
    let _ = std::fs::remove_dir_all(d);
}

/// Bounds of the 300-step perception test. Measured on seed 1 (the
/// tracker's loop closing runs on a thread, so runs vary a little): ATE
/// 5.1, wall IoU 0.74, object precision 0.89 and recall 0.85; the bounds
/// leave room for that and stop a real regression.
const PERCEPTION_MAX_ATE: f64 = 15.0;
const PERCEPTION_MIN_WALL_IOU: f64 = 0.5;
const PERCEPTION_MIN_OBJECT_PRECISION: f64 = 0.75;
const PERCEPTION_MIN_OBJECT_RECALL: f64 = 0.7;

/// The reconstructed map with the published detector, 300 steps of
/// deathmatch: scores within the bounds measured for it (results/perception.md
/// gives the 1,000-step figures).
#[test]
fn perception_eval_scores_the_reconstructed_map_against_the_oracle() {
    let d = tmp("perception");
    let png = d.join("maps.png");
    let detector = published_detector();
    let out = bin()
        .args(["perception", "eval", "--steps", "300", "--seed", "1", "--json", "--detector"])
        .arg(&detector)
        .arg("--png")
        .arg(&png)
        .output()
        .expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let f = |k: &str| j[k].as_f64().unwrap_or(f64::NAN);
    assert_eq!(j["steps"], 300);
    assert!(f("ate_rmse") < PERCEPTION_MAX_ATE, "{j}");
    assert!(f("tracked_fraction") > 0.9, "{j}");
    assert!(f("wall_iou") > PERCEPTION_MIN_WALL_IOU, "{j}");
    assert!(f("object_precision") > PERCEPTION_MIN_OBJECT_PRECISION, "{j}");
    assert!(f("object_recall") > PERCEPTION_MIN_OBJECT_RECALL, "{j}");
    assert!(f("object_error") < 32.0, "{j}");
    assert!(f("objects_required") > 100.0, "{j}");
    assert_eq!(j["incremental_equals_full"], true, "{j}");
    for k in ["detect_ms", "track_ms", "integrate_ms", "project_ms", "render_ms"] {
        assert!(f(k) > 0.0, "{k}: {j}");
    }
    let bytes = std::fs::read(&png).expect("png written");
    assert!(bytes.starts_with(b"\x89PNG"), "a PNG");
    let _ = std::fs::remove_dir_all(d);
}

/// Training on the reconstructed map: two games, each encoded on its own
/// thread, short episodes; every finished episode's perception scores are
/// logged to `perception.csv` (the trajectory and walls against the
/// ground truth on the observations; no labels buffer in training, so the
/// objects' columns stay empty).
#[test]
fn training_on_the_reconstructed_map_logs_its_perception_scores() {
    let d = tmp("rsm-train");
    let detector = published_detector();
    let cfg = d.join("rsm-tiny.toml");
    std::fs::write(
        &cfg,
        format!(
            "name = 'rsm-tiny'\n[env]\nscenario = 'deathmatch'\nepisode_timeout = 240\n\
             [input]\nfpv = true\n[input.map]\nkind = 'reconstructed'\n[input.render]\negocentric = true\n\
             [input.perception]\ndetector = '{}'\n[replay]\ncapacity = 1000\n\
             [train]\ntotal_steps = 240\nlearning_starts = 100\neval_every = 0\neval_episodes = 1\n\
             checkpoint_every = 240\nworkers = 2\nthreads = 1\n[learner]\ntarget_update_steps = 100\n",
            detector.display()
        ),
    )
    .expect("write");
    let run = d.join("run");
    let out = bin().args(["train", "--config"]).arg(&cfg).arg("--out").arg(&run).output().expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let csv = std::fs::read_to_string(run.join("perception.csv")).expect("perception.csv");
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).expect(name);
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    // 240 tics are 60 steps: each game finishes at least one episode.
    assert!(rows.len() >= 2, "{csv}");
    for r in &rows {
        let f = |name: &str| r[col(name)].parse::<f64>().unwrap_or(f64::NAN);
        assert!(f("frames") >= 30.0, "{csv}");
        assert!(f("ate_rmse") < PERCEPTION_MAX_ATE, "{csv}");
        assert!(f("tracked_fraction") > 0.8, "{csv}");
        assert!((0.0..=1.0).contains(&f("wall_iou")), "{csv}");
        assert_eq!(r[col("object_precision")], "", "{csv}");
    }
    let slots: std::collections::BTreeSet<&str> = rows.iter().map(|r| r[col("slot")]).collect();
    assert_eq!(slots.len(), 2, "{csv}");
    let _ = std::fs::remove_dir_all(d);
}

/// `play --map rsm --record` records FPV | reconstructed map | oracle map.
#[test]
fn play_records_the_reconstructed_map_beside_the_oracle() {
    let d = tmp("play-rsm");
    let gif = d.join("rsm.gif");
    let detector = published_detector();
    let out = bin()
        .args(["play", "--policy", "explore", "--map", "rsm", "--god", "--max-steps", "20", "--detector"])
        .arg(&detector)
        .arg("--record")
        .arg(&gif)
        .output()
        .expect("runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(&gif).expect("gif written");
    assert!(bytes.starts_with(b"GIF89a"), "a GIF");
    // 320 FPV + two 240-px maps wide, 240 high.
    assert_eq!((u16::from_le_bytes([bytes[6], bytes[7]]), u16::from_le_bytes([bytes[8], bytes[9]])), (800, 240));
    let _ = std::fs::remove_dir_all(d);
}

/// The detector the repository publishes (`models/detector`).
fn published_detector() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/detector")
}
