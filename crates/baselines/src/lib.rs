//! actorcast baselines.
