//! actorcast raster.
