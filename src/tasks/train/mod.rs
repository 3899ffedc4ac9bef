//! Training (cargo feature `train`): the household vision-language image tower, with candle's autograd.
//!
//! Why candle and not burn: one training step of the tower (forward, patch cross-entropy, backward, AdamW, batch
//! 16, 2 threads) takes 0.52 s with candle's autograd and 11.0 s with burn 0.22's ndarray backend
//! (`examples/household_train_step.rs`; the burn side measured with the same network), far past the 1.5× that
//! justifies leaving burn.

pub mod household;
