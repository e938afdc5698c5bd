//! The one integration-test binary (ripgrep style): every end-to-end and reference test, with
//! shared helpers in `helpers`.

mod backends;
mod bad_input;
mod defaults;
mod evaluation;
mod helpers;
mod kitti_drives;
mod kitti_sample;
mod localization;
mod manifest;
mod odometry;
mod opencv_reference;
mod pretrained;
mod synth;
mod training;
