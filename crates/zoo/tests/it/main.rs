//! The zoo's integration tests in one binary: every test binary links burn with its flex and wgpu
//! backends (about 110 MB each in release), so one binary instead of six saves CI disk and link time.

mod common;

mod calibration;
mod gpu;
mod init_golden;
mod models;
mod scene_data;
mod stream;
mod train;
