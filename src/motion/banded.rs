//! The block-banded (and periodic) SPD solve.

#[derive(Clone, Debug)]
pub struct BlockBanded;

#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[error("matrix is not positive definite at block {block}")]
pub struct FactorError {
    pub block: usize,
}
