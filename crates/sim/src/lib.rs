//! actorcast sim.
