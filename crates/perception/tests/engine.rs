//! The reconstructed map against the real engine, with the published
//! detector (`models/detector`).

use std::path::PathBuf;

use slamdoom_core::{GameVars, Observation, Pose};
use slamdoom_doom::policy::{ExplorePolicy, Policy};
use slamdoom_doom::{Buffers, Env, EnvConfig};
use slamdoom_perception::{PerceptionConfig, ReconstructedSource};
use slamdoom_semmap::{EpisodeInfo, MapSource, SemanticMap};

fn detector() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../models/detector")
}

/// Deterministic settings: the tracker's loop closing inline, not on a
/// thread whose timing could change what a frame sees.
fn config() -> PerceptionConfig {
    PerceptionConfig { detector: detector(), loop_thread: false, ..PerceptionConfig::default() }
}

/// Frames of the explore policy on deathmatch with every ground-truth
/// buffer on, and the actions that led to each.
fn play(steps: usize, seed: u64) -> (Vec<Observation>, Vec<String>) {
    let mut env = Env::new(EnvConfig {
        buffers: Buffers { depth: true, labels: true, objects: true, sectors: true },
        god_mode: true,
        episode_timeout: Some((steps as u32 + 50) * 4 + 100),
        ..EnvConfig::default()
    })
    .expect("engine starts");
    let set = env.action_set().clone();
    let mut policy = ExplorePolicy::new(&set, seed).expect("explore actions");
    let mut obs = env.reset(seed).expect("reset");
    let (mut frames, mut actions) = (Vec::new(), vec![String::new()]);
    for _ in 0..steps {
        let a = policy.act(&obs);
        frames.push(obs.clone());
        actions.push(set.actions[a].name.clone());
        let s = env.step(a).expect("step");
        assert!(!s.done, "god mode keeps the episode going");
        obs = s.obs;
    }
    frames.push(obs);
    env.close();
    (frames, actions)
}

fn run(frames: &[Observation], actions: &[String]) -> Vec<SemanticMap> {
    let mut src = ReconstructedSource::new(&config(), true, 4, 1).expect("the published detector loads");
    src.reset(&EpisodeInfo::new(std::sync::Arc::new(Vec::new()))).expect("reset");
    frames
        .iter()
        .zip(actions)
        .map(|(o, a)| {
            if !a.is_empty() {
                src.set_action(a);
            }
            src.update(o).expect("frame").clone()
        })
        .collect()
}

/// The ground truth carried on the observations never reaches the map:
/// with the labels buffer, the label and object lists, the sectors, the
/// pose and the game variables stripped, the maps are the same, frame for
/// frame.
#[test]
fn no_ground_truth_enters_the_reconstructed_map() {
    let (frames, actions) = play(80, 3);
    assert!(frames.iter().any(|o| !o.labels.is_empty()) && frames[0].sectors.is_some(), "the truth is there");
    let stripped: Vec<Observation> = frames
        .iter()
        .map(|o| Observation {
            labels_buffer: None,
            labels: Vec::new(),
            objects: Vec::new(),
            sectors: None,
            pose: Pose::default(),
            vars: GameVars::default(),
            tic: 0,
            ..o.clone()
        })
        .collect();
    let (full, bare) = (run(&frames, &actions), run(&stripped, &actions));
    assert_eq!(full.len(), bare.len());
    for (t, (a, b)) in full.iter().zip(&bare).enumerate() {
        assert_eq!(a, b, "frame {t}");
    }
    let last = full.last().expect("frames");
    assert!(!last.walls.is_empty(), "80 frames build walls");
    assert!(full.iter().any(|m| !m.objects.is_empty()), "and see objects");
    // The agent moved, in the map's own frame (it starts at the origin).
    assert_eq!(full[0].agent.x, 0.0);
    assert!(last.agent.x.hypot(last.agent.y) > 20.0, "{:?}", last.agent);
}
