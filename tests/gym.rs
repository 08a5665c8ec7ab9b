//! The Gymnasium bridge end to end (needs the `gymnasium` package in the
//! project's venv; `scripts/test` installs it): our envs and Gymnasium's,
//! stepped through the bridge, agree step for step; a `gym:` env trains,
//! evaluates and resumes like ours; a child that dies mid-run stops training
//! with a one-line error and the run keeps what it learnt.

mod common;

use std::process::Output;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use trainer::env::gym::{self, GymEnv, GymVector};
use trainer::env::{Env, VectorEnv};
use trainer::envs;
use trainer::envs::EnvId;
use trainer::pixels::PixelSettings;

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Gymnasium's env from `reset(seed)` and ours from the same start state,
/// stepped with the same actions until the episode ends: every observation,
/// reward and flag equal.
fn same_trajectories(ours: EnvId, gym_id: &str, seeds: std::ops::Range<u64>) -> usize {
    let Ok(EnvId::Gym(name)) = format!("gym:{gym_id}").parse::<EnvId>() else {
        panic!("gym:{gym_id} is a Gymnasium id");
    };
    gym::spec(name).unwrap_or_else(|why| {
        panic!("gym:{gym_id} cannot run ({why}); scripts/test (or scripts/python-extras) installs gymnasium")
    });
    let mut steps = 0;
    for seed in seeds {
        let mut theirs = GymEnv::new(name, seed).expect("the bridge starts");
        let first = theirs.reset().expect("Gymnasium resets");
        let state = theirs.internal_state().expect("classic control has a state");
        let mut mine = envs::make(ours, 0, PixelSettings::default()).expect("ours build");
        let obs = mine
            .set_state(&state)
            .expect("Gymnasium's start is a valid state");
        assert_eq!(obs, first, "{gym_id} seed {seed}: the first observation");
        let mut rng = StdRng::seed_from_u64(seed);
        loop {
            let action = rng.random_range(0..mine.n_actions());
            let a = mine.step(action).expect("ours step");
            let b = theirs.step(action).expect("Gymnasium steps");
            steps += 1;
            assert_eq!(a, b, "{gym_id} seed {seed}, step {steps}");
            if a.done() {
                break;
            }
        }
    }
    steps
}

#[test]
fn gymnasium_through_the_bridge_and_our_envs_give_the_same_trajectories() {
    let cartpole = same_trajectories(EnvId::CartPole, "CartPole-v1", 0..6);
    let mountaincar = same_trajectories(EnvId::MountainCar, "MountainCar-v0", 0..3);
    let acrobot = same_trajectories(EnvId::Acrobot, "Acrobot-v1", 0..3);
    // Random CartPole episodes last ~22 steps; the other two run to their limits.
    assert!(cartpole > 60, "{cartpole} CartPole steps compared");
    assert_eq!(
        mountaincar,
        3 * 200,
        "MountainCar runs to its 200-step truncation"
    );
    assert_eq!(acrobot, 3 * 500, "Acrobot runs to its 500-step truncation");
}

#[test]
fn the_spec_comes_from_gymnasium_and_a_bad_id_is_one_line() {
    let id: EnvId = "gym:CartPole-v1".parse().expect("probe");
    assert_eq!(id.name(), "gym:CartPole-v1");
    assert_eq!(id.file_name(), "gym-CartPole-v1");
    assert!(!id.is_pixels() && id.is_external());
    let EnvId::Gym(name) = id else { panic!("a gym id") };
    let spec = gym::spec(name).expect("spec kept");
    assert_eq!(spec.n_actions, 2);
    assert_eq!(spec.obs_shape, vec![4]);
    assert_eq!(spec.reward_threshold, Some(475.0));
    assert_eq!(spec.max_episode_steps, Some(500));
    let env = envs::make(id, 0, PixelSettings::default()).expect("starts");
    assert_eq!(env.max_episode_steps(), Some(500));

    let out = common::trainer()
        .args(["train", "--env", "gym:NoSuchEnv-v0", "--quiet"])
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2));
    let err = stderr(&out);
    assert!(
        err.contains("env gym:NoSuchEnv-v0: gymnasium.make failed") && err.trim().lines().count() == 1,
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn a_gym_env_trains_evaluates_and_resumes_like_ours() {
    let dir = common::temp_dir("gym-train");
    let run = dir.join("run");
    let train = |extra: &[&str]| {
        common::trainer()
            .args(["train", "--env", "gym:CartPole-v1", "--quiet", "--run-dir"])
            .arg(&run)
            .args([
                "--set",
                "total_timesteps=3000",
                "--set",
                "hidden=[32]",
                "--set",
                "checkpoint_frequency=1000",
                "--set",
                "eval_frequency=1000",
            ])
            .args(extra)
            .output()
            .expect("runs")
    };
    let out = train(&["--set", "max_episodes=20"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let cfg = std::fs::read_to_string(run.join("config.toml")).expect("config.toml");
    assert!(cfg.contains("env = \"gym:CartPole-v1\""), "{cfg}");
    assert!(
        cfg.contains("solved_threshold = 475.0"),
        "Gymnasium's threshold: {cfg}"
    );
    assert!(run.join("eval.json").is_file() && run.join("checkpoints/best.safetensors").is_file());

    let eval = common::trainer()
        .args(["eval", "--episodes", "2", "--run"])
        .arg(&run)
        .output()
        .expect("runs");
    assert!(eval.status.success(), "{}", stderr(&eval));
    let gif = common::trainer()
        .args(["eval", "--episodes", "1", "--gif"])
        .arg(dir.join("x.gif"))
        .arg("--run")
        .arg(&run)
        .output()
        .expect("runs");
    assert_eq!(gif.status.code(), Some(2));
    assert!(
        stderr(&gif).contains("gym:CartPole-v1 has none"),
        "{}",
        stderr(&gif)
    );

    // Resume past the episode cap.
    let resumed = common::trainer()
        .args(["train", "--quiet", "--set", "max_episodes=0", "--resume"])
        .arg(&run)
        .output()
        .expect("runs");
    assert!(resumed.status.success(), "{}", stderr(&resumed));
    let rows = common::metrics_rows(&run);
    assert!(
        rows.len() > 20,
        "resumed past the 20-episode cap: {} rows",
        rows.len()
    );
    assert!(rows.iter().all(|r| r.1 <= 3000), "{rows:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_child_that_dies_mid_run_stops_training_and_the_run_keeps_its_state() {
    let dir = common::temp_dir("gym-dies");
    // A Python that runs the bridge with Gymnasium's env dying after 1 500 steps.
    let fake = dir.join("python");
    let real = gym::python();
    std::fs::write(
        &fake,
        format!(
            r#"#!/bin/sh
exec "{real}" -c "import gymnasium, os
_make = gymnasium.make
def make(*args, **kwargs):
    env = _make(*args, **kwargs)
    step, n = env.step, [0]
    def dying(action):
        n[0] += 1
        if n[0] > 1500:
            os._exit(9)
        return step(action)
    env.step = dying
    return env
gymnasium.make = make
$2" "$3"
"#,
            real = real.display()
        ),
    )
    .expect("fake python");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).expect("chmod");
    }
    let run = dir.join("run");
    let out = common::trainer()
        .env("TRAINER_PYTHON", &fake)
        .args(["train", "--env", "gym:CartPole-v1", "--quiet", "--run-dir"])
        .arg(&run)
        .args([
            "--set",
            "total_timesteps=5000",
            "--set",
            "hidden=[32]",
            "--set",
            "checkpoint_frequency=1000",
            "--set",
            "eval_frequency=0",
        ])
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    let err = stderr(&out);
    let line = err.lines().find(|l| l.starts_with("error:")).unwrap_or_default();
    assert!(
        line.contains("env gym:CartPole-v1: the Python child process exited (exit status: 9)"),
        "{err}"
    );
    assert!(line.contains("training stopped at step 1501"), "{line}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(run.join("checkpoints/resume.safetensors").is_file());
    assert!(run.join("checkpoints/latest.safetensors").is_file());
    let rows = common::metrics_rows(&run);
    assert!(!rows.is_empty() && rows.iter().all(|r| r.1 <= 1500), "{rows:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_atari_game_goes_through_the_pixel_pipeline_and_trains() {
    let id: EnvId = "gym:ALE/Pong-v5"
        .parse()
        .unwrap_or_else(|e| panic!("{e}; scripts/test installs ale-py"));
    assert!(id.is_pixels(), "uint8 images take the pixel pipeline");
    let EnvId::Gym(name) = id else { panic!("a gym id") };
    let spec = gym::spec(name).expect("spec");
    assert_eq!(spec.obs_shape, vec![210, 160, 3]);
    assert_eq!(spec.n_actions, 6);
    let settings = PixelSettings {
        frame_size: 84,
        frame_width: 84,
        frame_stack: 4,
        action_repeat: 1,
        crop: None,
    };
    let mut pong = envs::make(id, 0, settings).expect("starts");
    assert_eq!(pong.observation_dim(), 4 * 84 * 84);
    let first = pong.reset().expect("Pong resets");
    let frame = 84 * 84;
    assert_eq!(
        &first[..frame],
        &first[3 * frame..],
        "a reset stacks its first frame"
    );
    let levels: std::collections::HashSet<u32> = first[..frame].iter().map(|&g| g as u32).collect();
    assert!(levels.len() > 2 && first.iter().all(|&g| (0.0..=255.0).contains(&g)));
    let mut moved = false;
    for _ in 0..60 {
        let step = pong.step(2).expect("Pong steps");
        moved |= step.obs[3 * frame..] != first[3 * frame..];
    }
    assert!(moved, "the newest frame changes as the game runs");

    let dir = common::temp_dir("gym-pong");
    let run = dir.join("run");
    let out = common::trainer()
        .args(["train", "--env", "gym:ALE/Pong-v5", "--quiet", "--run-dir"])
        .arg(&run)
        .args([
            "--set",
            "total_timesteps=300",
            "--set",
            "learning_starts=200",
            "--set",
            "buffer_size=1000",
            "--set",
            "eval_frequency=0",
            "--set",
            "eval_episodes=1",
            "--set",
            "eval_max_steps=100",
        ])
        .output()
        .expect("runs");
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(run.join("checkpoints/best.safetensors").is_file());
    let cfg = std::fs::read_to_string(run.join("config.toml")).unwrap_or_default();
    assert!(
        cfg.contains("network = \"nature\"") && cfg.contains("action_repeat = 1"),
        "{cfg}"
    );

    // The frame replay and the pixel pipeline take one env; the refusal
    // is the config's, before any folder is made.
    let vector = dir.join("vector");
    let out = common::trainer()
        .args([
            "train",
            "--env",
            "gym:ALE/Pong-v5",
            "--quiet",
            "--set",
            "num_envs=2",
            "--run-dir",
        ])
        .arg(&vector)
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains(
            "num_envs = 2 steps copies of an env observed as a vector; gym:ALE/Pong-v5 steps one env"
        ),
        "{}",
        stderr(&out)
    );
    assert!(!vector.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

/// `num_envs` copies of a Gymnasium env in one child step as the same
/// number of single envs seeded seed + i: every observation, reward, flag
/// and next episode's start equal, copy by copy; and a run trains on them.
#[test]
fn a_gymnasium_vector_env_in_one_child_steps_as_its_copies_alone() {
    let Ok(EnvId::Gym(name)) = "gym:CartPole-v1".parse::<EnvId>() else {
        panic!("a Gymnasium id");
    };
    let (seed, n) = (11u64, 3usize);
    let mut vector =
        VectorEnv::gym(GymVector::new(name, seed, n).expect("the child starts")).expect("resets");
    assert_eq!(
        (vector.len(), vector.observation_dim(), vector.n_actions()),
        (3, 4, 2)
    );
    let mut alone: Vec<GymEnv> = (0..n as u64)
        .map(|i| GymEnv::new(name, seed + i).expect("the bridge starts"))
        .collect();
    for (i, env) in alone.iter_mut().enumerate() {
        assert_eq!(
            env.reset().expect("resets"),
            vector.observation(i),
            "copy {i}'s first observation"
        );
    }
    let mut rng = StdRng::seed_from_u64(seed);
    let (mut steps, mut ended) = (Vec::new(), 0);
    for t in 0..300 {
        let actions: Vec<usize> = (0..n).map(|_| rng.random_range(0..2)).collect();
        vector.step(&actions, &mut steps).expect("a vector step");
        for (i, step) in steps.drain(..).enumerate() {
            let single = alone[i].step(actions[i]).expect("a step");
            assert_eq!(step, single, "copy {i} at step {t}");
            let episode = vector.advance(i, step).expect("advances");
            if single.done() {
                let first = alone[i].reset().expect("resets");
                assert_eq!(
                    vector.observation(i),
                    &first[..],
                    "copy {i}'s next start at step {t}"
                );
                assert!(episode.is_some_and(|e| e.length > 0));
                ended += 1;
            } else {
                assert_eq!(episode, None);
            }
        }
    }
    assert!(ended > 20, "episodes ended and restarted in the child ({ended})");

    let dir = common::temp_dir("gym-vector");
    let run = dir.join("run");
    let out = common::trainer()
        .args(["train", "--env", "gym:CartPole-v1", "--quiet", "--run-dir"])
        .arg(&run)
        .args([
            "--set",
            "num_envs=4",
            "--set",
            "total_timesteps=2000",
            "--set",
            "eval_episodes=2",
        ])
        .output()
        .expect("runs");
    assert!(out.status.success(), "{}", stderr(&out));
    let rows = common::metrics_rows(&run);
    assert!(rows.len() > 40 && rows.iter().all(|r| r.1 <= 2000), "{rows:?}");
    assert!(run.join("eval.json").is_file());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Our MinAtar games and the `minatar` package's through the bridge
/// (`gym:MinAtar/<Game>-v1`, boolean boxes sent as channel-major planes),
/// seeded alike and given the same actions: every observation, reward and
/// flag equal, across episode ends.
#[test]
fn minatar_through_the_bridge_and_our_games_step_alike() {
    use trainer::env::minatar::{Game, MinAtar};
    for game in Game::ALL {
        let gym_id = format!("gym:{}", game.gymnasium_id(true));
        let Ok(EnvId::Gym(name)) = gym_id.parse::<EnvId>() else {
            panic!("{gym_id} is a Gymnasium id");
        };
        let spec = gym::spec(name)
            .unwrap_or_else(|why| panic!("{gym_id} cannot run ({why}); scripts/test installs minatar"));
        assert_eq!(spec.planes(), Some((game.channels(), 10, 10)), "{gym_id}");
        let id: EnvId = gym_id.parse().expect("an id");
        assert_eq!(id.planes(), Some((game.channels(), 10, 10)));
        let seed = 21;
        let mut theirs = GymEnv::new(name, seed).expect("the bridge starts");
        let mut ours = MinAtar::new(game, true, seed);
        assert_eq!(
            theirs.reset().expect("resets"),
            ours.reset().expect("resets"),
            "{gym_id}"
        );
        let mut rng = StdRng::seed_from_u64(seed);
        let mut ends = 0;
        for t in 0..600 {
            let action = rng.random_range(0..ours.n_actions());
            let (a, b) = (
                ours.step(action).expect("steps"),
                theirs.step(action).expect("steps"),
            );
            assert_eq!(a, b, "{gym_id} step {t}");
            if a.done() {
                ends += 1;
                assert_eq!(
                    ours.reset().expect("resets"),
                    theirs.reset().expect("resets"),
                    "{gym_id} step {t}"
                );
            }
        }
        assert!(
            ends > 0 || game == Game::Freeway,
            "{gym_id}: episodes ended ({ends})"
        );
    }
}
