//! actorcast logs.
