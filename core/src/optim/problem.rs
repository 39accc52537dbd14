//! A sparse nonlinear least-squares problem (Ceres' `Problem`, reduced to what bundle
//! adjustment needs).
//!
//! The objective is Ceres' `F(x) = ½ Σᵢ ρᵢ(‖rᵢ(x)‖²)` over residual blocks `rᵢ`, each a
//! [`CostFunction`] of a few parameter blocks with an optional robust loss `ρᵢ`
//! ([`RobustLoss`]; none means `ρ(s) = s`).
//!
//! Parameter blocks live on a [`Manifold`] (Euclidean, rotation, pose). A block can be held
//! constant as a whole ([`Problem::set_constant`]) or in some of its *tangent* coordinates
//! ([`Problem::set_constant_coordinates`]; for a Euclidean block that is a subset of its
//! values, e.g. a camera's principal point — Ceres' `SubsetManifold`). Blocks marked with
//! [`Problem::set_eliminated`] (3D points in bundle adjustment) are eliminated by the Schur
//! complement; every residual block may touch at most one variable eliminated block.

use std::sync::Arc;

use super::loss::RobustLoss;
use super::manifold::Manifold;

/// The largest number of parameter blocks one residual block may depend on.
pub const MAX_BLOCKS_PER_RESIDUAL: usize = 6;

/// Index of a parameter block in its [`Problem`].
pub type BlockId = usize;

/// A residual block's function with analytic Jacobians.
///
/// Implementations must be thread-safe: solvers evaluate many residual blocks at once.
pub trait CostFunction: Send + Sync {
    /// Number of residuals `m`.
    fn num_residuals(&self) -> usize;

    /// The manifolds of the parameter blocks this function expects, in argument order.
    fn parameter_manifolds(&self) -> &[Manifold];

    /// Evaluates the residuals at `parameters` (one slice per block, ambient values).
    ///
    /// With `jacobians`, also writes for every block `j` the row-major `m × tangent_size(j)`
    /// matrix `∂r(x ⊞ δ)/∂δ_j` at `δ = 0` (see [`Manifold`]) into `jacobians[j]`, including
    /// blocks the problem holds constant. Returns false when the residual cannot be
    /// evaluated (the solver then treats the point as infeasible, like Ceres).
    fn evaluate(&self, parameters: &[&[f64]], residuals: &mut [f64], jacobians: Option<&mut [&mut [f64]]>) -> bool;
}

/// A parameter block: its values and how they may move.
#[derive(Debug, Clone)]
pub struct ParameterBlock {
    pub values: Vec<f64>,
    pub manifold: Manifold,
    pub constant: bool,
    /// Per tangent coordinate: true when held constant.
    pub constant_coordinates: Vec<bool>,
    pub eliminated: bool,
}

impl ParameterBlock {
    /// Number of tangent coordinates the solver may move (0 for a constant block).
    pub fn free_size(&self) -> usize {
        if self.constant {
            0
        } else {
            self.constant_coordinates.iter().filter(|c| !**c).count()
        }
    }
}

/// A residual block: a cost function, its loss and its parameter blocks.
pub struct ResidualBlock {
    pub cost: Arc<dyn CostFunction>,
    /// Index into [`Problem::losses`]; None for the trivial loss.
    pub loss: Option<usize>,
    pub blocks: Vec<BlockId>,
}

/// Why a problem could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProblemError {
    #[error("parameter block {block}: {count} values given, manifold {manifold:?} needs {expected}")]
    WrongBlockSize { block: BlockId, manifold: Manifold, count: usize, expected: usize },
    #[error("parameter block {block} has a non-finite value at index {index}")]
    NonFiniteValue { block: BlockId, index: usize },
    #[error("parameter block {0} does not exist")]
    UnknownBlock(BlockId),
    #[error("tangent coordinate {coordinate} of parameter block {block} is out of range (tangent size {size})")]
    BadCoordinate { block: BlockId, coordinate: usize, size: usize },
    #[error(
        "residual block {residual}: the cost function expects {expected} parameter blocks ({manifolds:?}), \
         {got} given"
    )]
    WrongBlockCount { residual: usize, expected: usize, got: usize, manifolds: Vec<Manifold> },
    #[error("residual block {residual}: argument {argument} expects manifold {expected:?}, block {block} is {got:?}")]
    ManifoldMismatch { residual: usize, argument: usize, block: BlockId, expected: Manifold, got: Manifold },
    #[error("residual block {residual}: depends on more than {MAX_BLOCKS_PER_RESIDUAL} parameter blocks")]
    TooManyBlocks { residual: usize },
    #[error("residual block {residual}: parameter block {block} appears twice")]
    DuplicateBlock { residual: usize, block: BlockId },
    #[error("residual block {residual}: depends on two variable eliminated blocks ({a} and {b}), the Schur complement needs at most one")]
    TwoEliminatedBlocks { residual: usize, a: BlockId, b: BlockId },
    #[error("loss {0} does not exist")]
    UnknownLoss(usize),
}

/// The problem: parameter blocks, losses and residual blocks.
#[derive(Default)]
pub struct Problem {
    pub blocks: Vec<ParameterBlock>,
    pub losses: Vec<Arc<dyn RobustLoss>>,
    pub residuals: Vec<ResidualBlock>,
}

impl Problem {
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a parameter block with its initial values.
    pub fn add_parameter_block(&mut self, values: &[f64], manifold: Manifold) -> Result<BlockId, ProblemError> {
        let id = self.blocks.len();
        if values.len() != manifold.ambient_size() {
            return Err(ProblemError::WrongBlockSize {
                block: id,
                manifold,
                count: values.len(),
                expected: manifold.ambient_size(),
            });
        }
        if let Some(index) = values.iter().position(|v| !v.is_finite()) {
            return Err(ProblemError::NonFiniteValue { block: id, index });
        }
        self.blocks.push(ParameterBlock {
            values: values.to_vec(),
            manifold,
            constant: false,
            constant_coordinates: vec![false; manifold.tangent_size()],
            eliminated: false,
        });
        Ok(id)
    }

    fn block_mut(&mut self, id: BlockId) -> Result<&mut ParameterBlock, ProblemError> {
        self.blocks.get_mut(id).ok_or(ProblemError::UnknownBlock(id))
    }

    /// Holds a whole block constant (or frees it again).
    pub fn set_constant(&mut self, id: BlockId, constant: bool) -> Result<(), ProblemError> {
        self.block_mut(id)?.constant = constant;
        Ok(())
    }

    /// Holds the given tangent coordinates of a block constant (in addition to those already held).
    pub fn set_constant_coordinates(&mut self, id: BlockId, coordinates: &[usize]) -> Result<(), ProblemError> {
        let block = self.block_mut(id)?;
        let size = block.manifold.tangent_size();
        for &c in coordinates {
            if c >= size {
                return Err(ProblemError::BadCoordinate { block: id, coordinate: c, size });
            }
            block.constant_coordinates[c] = true;
        }
        Ok(())
    }

    /// Marks a block for elimination by the Schur complement (Ceres' elimination group 0).
    pub fn set_eliminated(&mut self, id: BlockId, eliminated: bool) -> Result<(), ProblemError> {
        self.block_mut(id)?.eliminated = eliminated;
        Ok(())
    }

    /// Registers a robust loss; residual blocks refer to it by the returned index.
    pub fn add_loss(&mut self, loss: Arc<dyn RobustLoss>) -> usize {
        self.losses.push(loss);
        self.losses.len() - 1
    }

    /// Adds a residual block; checks the blocks against the cost function's manifolds.
    pub fn add_residual_block(
        &mut self,
        cost: Arc<dyn CostFunction>,
        loss: Option<usize>,
        blocks: &[BlockId],
    ) -> Result<usize, ProblemError> {
        let residual = self.residuals.len();
        let manifolds = cost.parameter_manifolds();
        if manifolds.len() != blocks.len() {
            return Err(ProblemError::WrongBlockCount {
                residual,
                expected: manifolds.len(),
                got: blocks.len(),
                manifolds: manifolds.to_vec(),
            });
        }
        if blocks.len() > MAX_BLOCKS_PER_RESIDUAL {
            return Err(ProblemError::TooManyBlocks { residual });
        }
        for (argument, (&b, &m)) in blocks.iter().zip(manifolds).enumerate() {
            let block = self.blocks.get(b).ok_or(ProblemError::UnknownBlock(b))?;
            if block.manifold != m {
                return Err(ProblemError::ManifoldMismatch {
                    residual,
                    argument,
                    block: b,
                    expected: m,
                    got: block.manifold,
                });
            }
            if blocks[..argument].contains(&b) {
                return Err(ProblemError::DuplicateBlock { residual, block: b });
            }
        }
        if let Some(l) = loss {
            if l >= self.losses.len() {
                return Err(ProblemError::UnknownLoss(l));
            }
        }
        self.residuals.push(ResidualBlock { cost, loss, blocks: blocks.to_vec() });
        Ok(residual)
    }

    pub fn num_residual_blocks(&self) -> usize {
        self.residuals.len()
    }

    /// Total number of scalar residuals.
    pub fn num_residuals(&self) -> usize {
        self.residuals.iter().map(|r| r.cost.num_residuals()).sum()
    }

    /// Values of a block (after solving: the solution).
    pub fn values(&self, id: BlockId) -> &[f64] {
        &self.blocks[id].values
    }
}
