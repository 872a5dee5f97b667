//! actorcast tracking.
