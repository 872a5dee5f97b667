//! actorcast metrics.
