//! Serialised capture listings kept while the index does not change.
//!
//! A booth's review pages poll the same few listings (the newest captures, a subject's
//! captures) far more often than captures are stored. Each answer is kept as the JSON bytes
//! sent, tagged with the store's [`index_generation`](rig_store::Store::index_generation) read
//! *before* the query ran; a later request with the same parsed query and the same generation
//! gets those bytes without touching SQLite or serialising again. Any change to the index
//! (commit, delete, quarantine, reconcile) changes the generation, so a kept answer is never
//! older than the index it reports. An answer made under an older generation than the one
//! kept is dropped, not stored.

use std::collections::HashMap;
use std::sync::Mutex;

use axum::body::Bytes;

/// Listings kept at most (distinct queries within one generation); past it, the kept ones are
/// forgotten at once (a bound on memory against a client walking many distinct queries).
const MAX_KEPT: usize = 256;

/// The kept listings of one index generation.
#[derive(Debug, Default)]
pub(crate) struct ListingCache {
    kept: Mutex<Kept>,
}

#[derive(Debug, Default)]
struct Kept {
    generation: u64,
    bodies: HashMap<String, Bytes>,
}

impl ListingCache {
    /// The body kept for `query` if it was made under `generation`.
    pub(crate) fn get(&self, generation: u64, query: &str) -> Option<Bytes> {
        let kept = self.lock();
        if kept.generation != generation {
            return None;
        }
        kept.bodies.get(query).cloned()
    }

    /// Keeps `body`, the answer to `query` made under `generation` (read before the query).
    pub(crate) fn put(&self, generation: u64, query: String, body: Bytes) {
        let mut kept = self.lock();
        if generation < kept.generation {
            return;
        }
        if generation > kept.generation || kept.bodies.len() >= MAX_KEPT {
            kept.bodies.clear();
            kept.generation = generation;
        }
        kept.bodies.insert(query, body);
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Kept> {
        // Only whole-value assignments happen under the lock: a panic cannot leave it torn.
        self.kept
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_body_is_served_only_for_its_query_and_generation() {
        let cache = ListingCache::default();
        cache.put(3, "a".into(), Bytes::from_static(b"[1]"));
        assert_eq!(cache.get(3, "a").as_deref(), Some(&b"[1]"[..]));
        assert_eq!(cache.get(3, "b"), None);
        assert_eq!(cache.get(4, "a"), None, "the index changed since");
        assert_eq!(cache.get(2, "a"), None);
    }

    #[test]
    fn a_newer_generation_replaces_the_kept_ones_and_an_older_answer_is_dropped() {
        let cache = ListingCache::default();
        cache.put(3, "a".into(), Bytes::from_static(b"old"));
        cache.put(5, "b".into(), Bytes::from_static(b"new"));
        assert_eq!(cache.get(5, "a"), None);
        assert_eq!(cache.get(5, "b").as_deref(), Some(&b"new"[..]));
        // A slow request that read generation 4 before its query finishes late.
        cache.put(4, "a".into(), Bytes::from_static(b"stale"));
        assert_eq!(cache.get(5, "a"), None);
        assert_eq!(cache.get(4, "a"), None);
    }

    #[test]
    fn memory_is_bounded_by_the_number_of_kept_listings() {
        let cache = ListingCache::default();
        for i in 0..(MAX_KEPT * 3) {
            cache.put(1, format!("q{i}"), Bytes::from_static(b"x"));
        }
        assert!(cache.lock().bodies.len() <= MAX_KEPT);
        assert!(cache.get(1, &format!("q{}", MAX_KEPT * 3 - 1)).is_some());
    }
}
