//! Robot models parsed once and shared: a bounded cache keyed by the SHA-256 of the URDF text,
//! with hit and miss counters. Every worker holds the same `Arc<RobotModel>`.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use crate::robot::error::RobotError;
use crate::robot::model::RobotModel;
use crate::robot::urdf::{MeshSource, model_from_urdf, urdf_id};

/// A bounded cache of models (oldest entry evicted first).
pub struct ModelCache {
    capacity: usize,
    entries: Mutex<VecDeque<Arc<RobotModel>>>,
    hits: AtomicU64,
    misses: AtomicU64,
}

impl ModelCache {
    /// A cache holding at most `capacity` models (at least one).
    pub fn new(capacity: usize) -> Self {
        ModelCache {
            capacity: capacity.max(1),
            entries: Mutex::new(VecDeque::new()),
            hits: AtomicU64::new(0),
            misses: AtomicU64::new(0),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, VecDeque<Arc<RobotModel>>> {
        // A panic while holding the lock cannot leave the deque inconsistent (every update is a
        // single push or pop), so a poisoned lock is still usable.
        self.entries.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The model with this id, if cached.
    pub fn get(&self, id: &str) -> Option<Arc<RobotModel>> {
        let found = self.lock().iter().find(|m| m.id == id).cloned();
        match found {
            Some(m) => {
                self.hits.fetch_add(1, Ordering::Relaxed);
                Some(m)
            }
            None => {
                self.misses.fetch_add(1, Ordering::Relaxed);
                None
            }
        }
    }

    /// The model of this URDF text: from the cache, or parsed and inserted.
    ///
    /// # Errors
    /// Any URDF error of [`model_from_urdf`].
    pub fn get_or_load(
        &self,
        urdf: &str,
        meshes: &MeshSource,
    ) -> Result<Arc<RobotModel>, RobotError> {
        let id = urdf_id(urdf);
        if let Some(m) = self.get(&id) {
            return Ok(m);
        }
        let m = Arc::new(model_from_urdf(urdf, meshes)?);
        let mut e = self.lock();
        if let Some(existing) = e.iter().find(|x| x.id == id) {
            return Ok(existing.clone());
        }
        if e.len() == self.capacity {
            e.pop_front();
        }
        e.push_back(m.clone());
        Ok(m)
    }

    /// (hits, misses, models held).
    pub fn stats(&self) -> (u64, u64, usize) {
        (
            self.hits.load(Ordering::Relaxed),
            self.misses.load(Ordering::Relaxed),
            self.lock().len(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::urdf::BAXTER_URDF;

    #[test]
    fn parses_once_and_evicts_the_oldest() {
        let c = ModelCache::new(1);
        let a = c.get_or_load(BAXTER_URDF, &MeshSource::default()).unwrap();
        let b = c.get_or_load(BAXTER_URDF, &MeshSource::default()).unwrap();
        assert!(Arc::ptr_eq(&a, &b));
        let small = r#"<robot name="r"><link name="a"/></robot>"#;
        c.get_or_load(small, &MeshSource::default()).unwrap();
        assert!(c.get(&a.id).is_none());
        let (hits, misses, held) = c.stats();
        assert_eq!((hits, held), (1, 1));
        assert!(misses >= 2);
    }
}
