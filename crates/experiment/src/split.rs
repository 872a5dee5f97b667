//! The project's one split policy: 3:1:1 into train / validation / test *by scene* (§4: "used 3:1:1
//! split"), never by sample, so no test actor's past is seen in training. The pipeline splits its
//! scene logs with it and `cargo xtask train` its simulated scenes.
//!
//! A scene's part is decided from its id and the seed alone ([`scene_draw`]): a stable hash, not a
//! shuffle of the whole list. So the split never needs every scene loaded first (a stream can place
//! each scene as it arrives), and a scene stays in its part when other scenes or sources are added:
//! a model's test scenes never become another run's training scenes because the data grew. The
//! proportions are 3:1:1 in expectation; only a part left with fewer than its minimum (a set of a
//! few scenes) takes the scenes nearest its range from the others ([`split_by_scene`]).

use anyhow::bail;
use sha2::{Digest, Sha256};

/// The three parts of a split, each in the order of the scenes' draws ([`scene_draw`]), a
/// pseudo-random order fixed by the seed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SceneSplit<T> {
    /// About three fifths of the scenes (at least 3 when there are 5).
    pub train: Vec<T>,
    /// About a fifth of the scenes (at least one).
    pub val: Vec<T>,
    /// About a fifth of the scenes (at least one).
    pub test: Vec<T>,
}

/// The draw of scene `id` under `seed`: a number in [0, 1) from the first 8 bytes of
/// SHA-256(`"actorcast-split-v1"`, seed as 8 little-endian bytes, id). It depends on nothing else, so
/// it is the same on every machine, in every run and whatever other scenes there are.
pub fn scene_draw(id: &str, seed: u64) -> f64 {
    let mut h = Sha256::new();
    h.update(b"actorcast-split-v1");
    h.update(seed.to_le_bytes());
    h.update(id.as_bytes());
    let digest = h.finalize();
    let mut top = [0u8; 8];
    top.copy_from_slice(&digest[..8]);
    // 53 bits: every value is exact in f64 and below 1.
    (u64::from_le_bytes(top) >> 11) as f64 / (1u64 << 53) as f64
}

/// Test below this draw, validation below [`VAL_BELOW`], training above (3:1:1).
const TEST_BELOW: f64 = 0.2;
/// See [`TEST_BELOW`].
const VAL_BELOW: f64 = 0.4;

/// Splits `scenes` 3:1:1 by scene: scene `s` goes to test when its [`scene_draw`] of `id(&s)` is
/// below 0.2, to validation below 0.4, to training otherwise, so a scene's part depends on its id and
/// the seed only. Ids must be unique. Needs at least 5 scenes; a part left with fewer than its
/// minimum (validation and test 1, training 3) takes, from the parts above theirs, the scenes whose
/// draws lie nearest its range, which only a set of a few scenes needs.
pub fn split_by_scene<T>(scenes: Vec<T>, seed: u64, id: impl Fn(&T) -> &str) -> anyhow::Result<SceneSplit<T>> {
    if scenes.len() < 5 {
        bail!("{} scenes: a 3:1:1 split by scene needs at least 5", scenes.len());
    }
    let mut parts: [Vec<(f64, T)>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    for s in scenes {
        let u = scene_draw(id(&s), seed);
        let part = if u < TEST_BELOW {
            2
        } else if u < VAL_BELOW {
            1
        } else {
            0
        };
        parts[part].push((u, s));
    }
    // Each part's range of draws: training [0.4, 1), validation [0.2, 0.4), test [0, 0.2).
    let ranges = [(VAL_BELOW, 1.0), (TEST_BELOW, VAL_BELOW), (0.0, TEST_BELOW)];
    for (part, min) in [(0usize, 3usize), (1, 1), (2, 1)] {
        while parts[part].len() < min {
            // The donor: the part with the most scenes above its own minimum.
            let spare = |p: usize| parts[p].len().saturating_sub(if p == 0 { 3 } else { 1 });
            let Some(donor) = (0..3).filter(|&p| p != part && spare(p) > 0).max_by_key(|&p| spare(p)) else {
                bail!("cannot give every part of the split its minimum scenes");
            };
            let (lo, hi) = ranges[part];
            let gap = |u: f64| if u < lo { lo - u } else { u - hi };
            let nearest =
                (0..parts[donor].len()).min_by(|&a, &b| gap(parts[donor][a].0).total_cmp(&gap(parts[donor][b].0))).unwrap_or_default();
            let moved = parts[donor].swap_remove(nearest);
            parts[part].push(moved);
        }
    }
    let [train, val, test] = parts.map(|mut p| {
        p.sort_by(|a, b| a.0.total_cmp(&b.0));
        p.into_iter().map(|(_, s)| s).collect()
    });
    Ok(SceneSplit { train, val, test })
}

/// The cross-set protocol's split: every scene of one dataset goes to training or validation (3:1,
/// the 3:1:1 split's proportions without its test fifth): validation when its [`scene_draw`] is below
/// 0.25, so a scene's part depends on its id and the seed only, as in [`split_by_scene`], except that
/// validation holds at least a quarter of the scenes (rounded to the nearest, at least 1, at most all
/// but 1): when fewer draws fall below 0.25, the lowest draws above it join validation.
///
/// The floor matters for a small set. Validation is what the run's σ̂ map (the per-step scale of
/// [`actorcast_scene::SigmaCalibration`]) and its model selection are fitted on, and real scenes
/// differ widely in their error scale. Without it, a draw can leave far fewer than a quarter: for
/// WOMD `val15` under seed 42 the draws put 2 of 15 scenes (264 samples) in validation. On held-out
/// scenes of each WOMD set (5 folds; the errors of the fitted linear model on the state and 10 past
/// positions, which the networks stay close to), a per-step scale fitted on 2 other scenes and adapted
/// online ([`actorcast_scene::OnlineSigma`]) scored a calibration error of 0.031 on `val15` against
/// 0.023 fitted on 4 (`val40`: 0.020 against 0.022). A scene that the floor moves into validation can
/// only move back to training when the set grows, never into a test split, so no scene a model has
/// seen becomes one it is tested on. Needs at least 2 scenes.
pub fn split_train_val<T>(scenes: Vec<T>, seed: u64, id: impl Fn(&T) -> &str) -> anyhow::Result<(Vec<T>, Vec<T>)> {
    if scenes.len() < 2 {
        bail!("{} scenes: a train / validation split by scene needs at least 2", scenes.len());
    }
    let mut drawn: Vec<(f64, T)> = scenes.into_iter().map(|s| (scene_draw(id(&s), seed), s)).collect();
    drawn.sort_by(|a, b| a.0.total_cmp(&b.0));
    let n = drawn.len();
    let quarter = (n + 2) / 4;
    let cut = drawn.partition_point(|(u, _)| *u < CROSS_SET_VAL_BELOW).max(quarter).clamp(1, n - 1);
    let train = drawn.split_off(cut);
    Ok((train.into_iter().map(|(_, s)| s).collect(), drawn.into_iter().map(|(_, s)| s).collect()))
}

/// Validation below this draw in [`split_train_val`] (3:1).
const CROSS_SET_VAL_BELOW: f64 = 0.25;

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn ids(n: usize, prefix: &str) -> Vec<String> {
        (0..n).map(|i| format!("{prefix}{i:05}")).collect()
    }

    fn sorted(mut v: Vec<String>) -> Vec<String> {
        v.sort();
        v
    }

    #[test]
    fn train_val_split_is_3_1_by_scene_and_deterministic() {
        let names = ids(400, "s");
        let (train, val) = split_train_val(names.clone(), 7, |s| s).unwrap();
        assert!((100..=120).contains(&val.len()), "{} of 400 validate", val.len());
        assert_eq!(split_train_val(names.clone(), 7, |s| s).unwrap(), (train.clone(), val.clone()));
        assert_eq!(sorted(train.into_iter().chain(val).collect()), sorted(names));
        for n in 2..8 {
            let (t, v) = split_train_val(ids(n, "x"), 3, |s| s).unwrap();
            assert!(!t.is_empty() && !v.is_empty() && t.len() + v.len() == n, "{n}: {t:?} {v:?}");
        }
        assert!(split_train_val(vec!["a".to_string()], 0, |s| s).is_err());
    }

    #[test]
    fn train_val_split_gives_validation_at_least_a_quarter_of_the_lowest_draws() {
        let mut floor_bound = 0;
        for n in 2..41 {
            for seed in 0..50 {
                let names = ids(n, "w");
                let (train, val) = split_train_val(names.clone(), seed, |s| s).unwrap();
                let quarter = ((n + 2) / 4).clamp(1, n - 1);
                let drawn_below = names.iter().filter(|s| scene_draw(s, seed) < 0.25).count();
                assert_eq!(val.len(), drawn_below.max(quarter).min(n - 1), "{n} scenes, seed {seed}");
                // Validation is always the lowest draws: every validation draw lies below every training one.
                let top_val = val.iter().map(|s| scene_draw(s, seed)).fold(f64::MIN, f64::max);
                let low_train = train.iter().map(|s| scene_draw(s, seed)).fold(f64::MAX, f64::min);
                assert!(top_val < low_train, "{n} scenes, seed {seed}: {top_val} ≥ {low_train}");
                floor_bound += usize::from(drawn_below < quarter);
            }
        }
        assert!(floor_bound > 100, "the floor is exercised ({floor_bound} splits)");
    }

    #[test]
    fn split_is_by_scene_3_1_1_and_deterministic() {
        let names = ids(1000, "s");
        let a = split_by_scene(names.clone(), 7, |s| s).unwrap();
        let b = split_by_scene(names.clone(), 7, |s| s).unwrap();
        assert_eq!(a, b);
        for (part, want) in [(&a.train, 600), (&a.val, 200), (&a.test, 200)] {
            assert!(part.len().abs_diff(want) <= 50, "{} scenes where 3:1:1 gives {want}", part.len());
        }
        let all: Vec<String> = a.train.iter().chain(&a.val).chain(&a.test).cloned().collect();
        assert_eq!(sorted(all), sorted(names));
        assert_ne!(split_by_scene(ids(1000, "s"), 8, |s| s).unwrap().test, a.test, "another seed, another split");
        assert!(split_by_scene(vec!["a".to_string(); 4], 1, |s| s).is_err());
    }

    #[test]
    fn a_scene_keeps_its_part_when_other_sources_are_added() {
        let first = ids(60, "womd-");
        let a = split_by_scene(first.clone(), 42, |s| s).unwrap();
        // A second source, and a third, added to the first.
        let grown: Vec<String> = ids(300, "av2-").into_iter().chain(first.clone()).chain(ids(40, "sim-")).collect();
        let b = split_by_scene(grown, 42, |s| s).unwrap();
        for (before, after) in [(&a.train, &b.train), (&a.val, &b.val), (&a.test, &b.test)] {
            for s in before {
                assert!(after.contains(s), "{s} left its part when sources were added");
            }
        }
        // The part is a function of the id and the seed alone.
        for s in &first {
            let part = |p: &SceneSplit<String>| [&p.train, &p.val, &p.test].iter().position(|v| v.contains(s));
            let u = scene_draw(s, 42);
            assert_eq!(
                part(&a),
                Some(if u < 0.2 {
                    2
                } else if u < 0.4 {
                    1
                } else {
                    0
                }),
                "{s}: draw {u}"
            );
        }
    }

    #[test]
    fn a_few_scenes_still_give_every_part_its_minimum() {
        for seed in 0..200 {
            let s = split_by_scene(ids(5, "x"), seed, |s| s).unwrap();
            assert_eq!((s.train.len(), s.val.len(), s.test.len()), (3, 1, 1), "seed {seed}");
            let s = split_by_scene(ids(7, "y"), seed, |s| s).unwrap();
            assert!(s.train.len() >= 3 && !s.val.is_empty() && !s.test.is_empty(), "seed {seed}: {s:?}");
        }
    }

    #[test]
    fn draws_are_fixed_numbers_in_the_unit_interval() {
        // Pinned: a change of the hash would move every scene of every user's runs.
        let u = scene_draw("11671609ebfa3185", 42);
        assert_eq!(u, 5_368_544_038_896_666.0 / (1u64 << 53) as f64, "{u}");
        assert!((0.0..1.0).contains(&u));
        assert_ne!(u, scene_draw("11671609ebfa3185", 43));
        assert_ne!(u, scene_draw("11671609ebfa3186", 42));
    }
}
