//! Diagnostics kept for questions still open (where a training step's time goes, what Fc and Fs
//! encode, the ground truth's box sizes): run them as examples, e.g.
//! `cargo run --release -p sketchgrasp-research --example fc_probe -- models/default 200 50000 train.bin`.
//! See `research/README.md`.
