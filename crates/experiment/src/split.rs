//! The project's one split policy: 3:1:1 into train / validation / test *by scene* (§4: "used 3:1:1
//! split"), never by sample, so no test actor's past is seen in training. The pipeline splits its
//! scene logs with it and `cargo xtask train` its simulated scenes.

use anyhow::bail;
use rand::SeedableRng;
use rand::seq::SliceRandom;

/// The three parts of a split, each in shuffled order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SceneSplit<T> {
    /// Three fifths of the scenes (the rest of what validation and test leave).
    pub train: Vec<T>,
    /// A fifth of the scenes (at least one).
    pub val: Vec<T>,
    /// A fifth of the scenes (at least one).
    pub test: Vec<T>,
}

/// Shuffles `scenes` with `seed` and cuts them 3:1:1 (validation and test get `n / 5` each, at least
/// one; training the rest). Which part a scene lands in depends only on the seed and the number of
/// scenes, not on what the items are. Needs at least 5 scenes.
pub fn split_by_scene<T>(mut scenes: Vec<T>, seed: u64) -> anyhow::Result<SceneSplit<T>> {
    if scenes.len() < 5 {
        bail!("{} scenes: a 3:1:1 split by scene needs at least 5", scenes.len());
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5117);
    scenes.shuffle(&mut rng);
    let n = scenes.len();
    let n_val = (n / 5).max(1);
    let n_test = (n / 5).max(1);
    let n_train = n - n_val - n_test;
    let test = scenes.split_off(n_train + n_val);
    let val = scenes.split_off(n_train);
    Ok(SceneSplit { train: scenes, val, test })
}

/// The cross-set protocol's split: every scene of one dataset goes to training or validation (3:1,
/// the 3:1:1 split's proportions without its test fifth: a quarter of the scenes, at least one,
/// validate), and the test scenes come from another dataset. Shuffled with `seed` as
/// [`split_by_scene`] shuffles; needs at least 2 scenes.
pub fn split_train_val<T>(mut scenes: Vec<T>, seed: u64) -> anyhow::Result<(Vec<T>, Vec<T>)> {
    if scenes.len() < 2 {
        bail!("{} scenes: a train / validation split by scene needs at least 2", scenes.len());
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x5117);
    scenes.shuffle(&mut rng);
    let n_val = (scenes.len() / 4).max(1);
    let val = scenes.split_off(scenes.len() - n_val);
    Ok((scenes, val))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn train_val_split_is_3_1_by_scene_and_deterministic() {
        let names: Vec<String> = (0..15).map(|i| format!("s{i}")).collect();
        let (train, val) = split_train_val(names.clone(), 7).unwrap();
        assert_eq!((train.len(), val.len()), (12, 3));
        assert_eq!(split_train_val(names.clone(), 7).unwrap(), (train.clone(), val.clone()));
        let mut all: Vec<String> = train.into_iter().chain(val).collect();
        all.sort();
        let mut want = names;
        want.sort();
        assert_eq!(all, want);
        assert_eq!(split_train_val(vec![1, 2], 0).unwrap().1.len(), 1);
        assert!(split_train_val(vec![1], 0).is_err());
    }

    #[test]
    fn split_is_by_scene_3_1_1_and_deterministic() {
        let names: Vec<String> = (0..10).map(|i| format!("s{i}")).collect();
        let a = split_by_scene(names.clone(), 7).unwrap();
        let b = split_by_scene(names.clone(), 7).unwrap();
        assert_eq!((a.train.len(), a.val.len(), a.test.len()), (6, 2, 2));
        assert_eq!(a.train, b.train);
        let mut all: Vec<String> = a.train.iter().chain(&a.val).chain(&a.test).cloned().collect();
        all.sort();
        let mut want = names;
        want.sort();
        assert_eq!(all, want);
        assert!(split_by_scene(vec!["a".to_string(); 4], 1).is_err());
    }

    #[test]
    fn the_parts_depend_on_the_count_not_on_the_items() {
        let idx = split_by_scene((0..16usize).collect(), 3).unwrap();
        let names = split_by_scene((0..16).map(|i| format!("scene-{i:04}")).collect(), 3).unwrap();
        let of = |v: &[usize]| v.iter().map(|i| format!("scene-{i:04}")).collect::<Vec<_>>();
        assert_eq!((of(&idx.train), of(&idx.val), of(&idx.test)), (names.train, names.val, names.test));
    }
}
