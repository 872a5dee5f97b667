//! Per-map values kept by a model between calls (prepared maps, uploaded GPU maps), keyed by the
//! map's `Arc` identity, the last [`MAP_CACHE`] maps.

use std::sync::{Arc, Mutex};

use actorcast_scene::Map;

use crate::model_dir::lock;

/// How many maps a cache keeps (the oldest is dropped first).
pub(crate) const MAP_CACHE: usize = 16;

/// Values derived from maps, by map identity.
#[derive(Debug)]
pub(crate) struct MapCache<T> {
    entries: Mutex<Vec<(Arc<Map>, Arc<T>)>>,
}

impl<T> Default for MapCache<T> {
    fn default() -> Self {
        Self { entries: Mutex::new(Vec::new()) }
    }
}

impl<T> MapCache<T> {
    /// The value of `map`, made by `make` when absent.
    pub(crate) fn get_or_insert(&self, map: &Arc<Map>, make: impl FnOnce() -> T) -> Arc<T> {
        match self.get_or_try_insert(map, || Ok::<T, std::convert::Infallible>(make())) {
            Ok(v) => v,
            Err(never) => match never {},
        }
    }

    /// The value of `map`, made by `make` (under the lock, so it is made once) when absent.
    pub(crate) fn get_or_try_insert<E>(&self, map: &Arc<Map>, make: impl FnOnce() -> Result<T, E>) -> Result<Arc<T>, E> {
        let mut cache = lock(&self.entries);
        if let Some((_, v)) = cache.iter().find(|(m, _)| Arc::ptr_eq(m, map)) {
            return Ok(Arc::clone(v));
        }
        let v = Arc::new(make()?);
        if cache.len() >= MAP_CACHE {
            cache.remove(0);
        }
        cache.push((Arc::clone(map), Arc::clone(&v)));
        Ok(v)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_map_is_made_once_and_the_oldest_is_dropped() {
        let cache = MapCache::<usize>::default();
        let maps: Vec<Arc<Map>> = (0..=MAP_CACHE).map(|_| Arc::new(Map::empty())).collect();
        let mut made = 0;
        for (i, m) in maps.iter().enumerate() {
            let v = cache
                .get_or_try_insert(m, || -> Result<usize, ()> {
                    made += 1;
                    Ok(i)
                })
                .unwrap();
            assert_eq!(*v, i);
        }
        assert_eq!(made, MAP_CACHE + 1);
        // The last map is cached; the first was dropped and is made again.
        assert_eq!(*cache.get_or_try_insert(&maps[MAP_CACHE], || -> Result<usize, ()> { Err(()) }).unwrap(), MAP_CACHE);
        assert!(cache.get_or_try_insert(&maps[0], || -> Result<usize, ()> { Err(()) }).is_err());
    }
}
