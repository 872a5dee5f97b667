//! actorcast zoo.
