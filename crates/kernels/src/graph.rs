//! The autodiff glue of every two-input kernel (an input `x` and a weight `w`): the dense, 1 × 1,
//! stem and depthwise extensions implement [`KernelOp`], and [`flex_and_autodiff!`] writes their
//! backend-extension impls: `Flex` runs the op's forward pass, `Autodiff<Flex>` records it with
//! [`record`]. One generic [`Backward`] impl checkpoints both inputs, and in the backward
//! pass hands them, contiguous, to the op with the output gradient and which of the two gradients
//! the graph needs.

use std::fmt::Debug;
use std::marker::PhantomData;

use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Flex};

/// The gradients of a kernel's `x` and `w`, each `None` when the graph did not ask for it.
pub(crate) type Grads = [Option<FlexTensor>; 2];

/// A CPU kernel of an input `x` and a weight `w` on burn's `Flex` backend.
pub(crate) trait KernelOp: Debug + Send + Sync + 'static {
    /// What the op needs besides its two inputs (stride and padding; `()` for none), kept on the
    /// graph for the backward pass.
    type Params: Copy + Debug + Send + Sync + 'static;

    /// The forward pass.
    fn forward(x: FlexTensor, w: FlexTensor, p: Self::Params) -> FlexTensor;

    /// The gradients of `x` and `w` from the output gradient `grad` (all three contiguous): entry
    /// `i` is `Some` exactly when `want[i]` (see [`wanted`]).
    fn backward(x: &FlexTensor, w: &FlexTensor, grad: &FlexTensor, p: Self::Params, want: [bool; 2]) -> Grads;
}

/// The backward step [`record`] puts on the graph for `O`.
#[derive(Debug)]
struct Recorded<O>(PhantomData<O>);

impl<O: KernelOp> Backward<Flex, 2> for Recorded<O> {
    type State = (NodeId, NodeId, O::Params);

    fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, checkpointer: &mut Checkpointer) {
        let (x_id, w_id, p) = ops.state;
        let grad = grads.consume::<Flex>(&ops.node).to_contiguous();
        let x = checkpointer.retrieve_node_output::<FlexTensor>(x_id).to_contiguous();
        let w = checkpointer.retrieve_node_output::<FlexTensor>(w_id).to_contiguous();
        let parents = ops.parents.map(|n| n.map(|n| n.id));
        let out = O::backward(&x, &w, &grad, p, parents.map(|n| n.is_some()));
        for (parent, g) in parents.into_iter().zip(out) {
            if let (Some(id), Some(g)) = (parent, g) {
                grads.register::<Flex>(id, g);
            }
        }
    }
}

/// `O` applied to autodiff tensors: the forward pass on `Flex`, recorded on the graph (both inputs
/// checkpointed) when either input tracks gradients.
pub(crate) fn record<O: KernelOp, C: CheckpointStrategy>(
    x: FloatTensor<Autodiff<Flex, C>>,
    w: FloatTensor<Autodiff<Flex, C>>,
    p: O::Params,
) -> FloatTensor<Autodiff<Flex, C>> {
    match Recorded::<O>(PhantomData).prepare::<C>([x.node(), w.node()]).compute_bound().stateful() {
        OpsKind::Tracked(mut prep) => {
            let xs = prep.checkpoint(&x);
            let ws = prep.checkpoint(&w);
            let out = O::forward(x.into_primitive(), w.into_primitive(), p);
            prep.finish((xs, ws, p), out)
        }
        OpsKind::UnTracked(prep) => prep.finish(O::forward(x.into_primitive(), w.into_primitive(), p)),
    }
}

/// `[dx(), dw()]`, each computed only when `want` asks for it.
pub(crate) fn wanted(want: [bool; 2], dx: impl FnOnce() -> FlexTensor, dw: impl FnOnce() -> FlexTensor) -> Grads {
    [want[0].then(dx), want[1].then(dw)]
}

/// The element-wise sum of `parts` (each `len` values), added in order: fixed partial sums combined
/// this way do not depend on how rayon scheduled them (seeded runs stay bit-reproducible).
pub(crate) fn sum_in_order<'a>(len: usize, parts: impl IntoIterator<Item = &'a [f32]>) -> Vec<f32> {
    let mut sum = vec![0.0f32; len];
    for part in parts {
        for (s, p) in sum.iter_mut().zip(part) {
            *s += p;
        }
    }
    sum
}

/// Implements a two-input extension trait's method for `Flex` (the [`KernelOp`]'s forward pass) and
/// `Autodiff<Flex>` (the same, recorded with [`record`]); the arguments after `x` and `weight` form the
/// op's `Params` tuple (`()` when there are none).
macro_rules! flex_and_autodiff {
    ($trait:ident :: $method:ident => $op:ty $(, $arg:ident : $ty:ty)*) => {
        impl $trait for burn::backend::Flex {
            fn $method(x: FloatTensor<Self>, weight: FloatTensor<Self> $(, $arg: $ty)*) -> FloatTensor<Self> {
                <$op as $crate::graph::KernelOp>::forward(x, weight, ($($arg,)*))
            }
        }

        impl<C: burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy> $trait for burn::backend::Autodiff<burn::backend::Flex, C> {
            fn $method(x: FloatTensor<Self>, weight: FloatTensor<Self> $(, $arg: $ty)*) -> FloatTensor<Self> {
                $crate::graph::record::<$op, C>(x, weight, ($($arg,)*))
            }
        }
    };
}
pub(crate) use flex_and_autodiff;
