//! Tensor placement: which tensor each node's output is a view of, which
//! tensors stay fp32, and, once every dispatch is emitted, where each tensor
//! lies in the activation arena by liveness.

use super::fuse::Fusions;
use super::{Builder, Dispatch, GpuError, IoLayout, Plan, Step, TensorInfo, View};
use crate::gpu::memory::{self, Lifetime};
use crate::model::graph::{Graph, Input, NodeId, Op};

/// A tensor of the arena, before placement.
pub(super) struct Def {
    pub(super) name: String,
    pub(super) channels: usize,
    pub(super) h: usize,
    pub(super) w: usize,
    pub(super) wide: bool,
}

impl Def {
    /// Elements of one batch item.
    pub(super) fn item(&self) -> usize {
        self.channels * self.h * self.w
    }
}

/// Where the placed tensors are, for the specialization constants.
pub(super) struct Placed<'a> {
    defs: &'a [Def],
    offsets: &'a [usize],
    storage_bytes: usize,
}

impl Placed<'_> {
    /// Offset of tensor `t` plus `extra` elements, in the elements of the
    /// view the kernel reads it through (fp32 for wide tensors).
    pub(super) fn at(&self, t: usize, extra: usize) -> u32 {
        let offset = if self.defs[t].wide {
            self.offsets[t] * self.storage_bytes / 4
        } else {
            self.offsets[t]
        };
        (offset + extra) as u32
    }
}

impl Builder<'_> {
    /// A new tensor of the plan's storage precision.
    pub(super) fn tensor(
        &mut self,
        name: impl Into<String>,
        channels: usize,
        h: usize,
        w: usize,
    ) -> usize {
        self.defs.push(Def {
            name: name.into(),
            channels,
            h,
            w,
            wide: false,
        });
        self.defs.len() - 1
    }

    /// A tensor that stays fp32 (see [`TensorInfo::wide`]).
    pub(super) fn wide(
        &mut self,
        name: impl Into<String>,
        channels: usize,
        h: usize,
        w: usize,
    ) -> usize {
        let t = self.tensor(name, channels, h, w);
        self.defs[t].wide = true;
        t
    }
}

/// Whether the op's kernel writes a whole tensor of its own, never a
/// channel slice (the sparse kernels); a concatenation then copies it in.
pub(super) fn writes_own_tensor(op: &Op) -> bool {
    matches!(
        op,
        Op::SparseConv { .. } | Op::SparseMask | Op::MaskDilate { .. }
    )
}

/// Gives every node that the dispatches read or write a [`View`]: a tensor
/// of its own, or channels of the concatenation it feeds (a concatenation
/// costs no copy). Fused intermediates and the outputs that live in the
/// disparity buffer get none.
///
/// The fp32 branch ([`TensorInfo::wide`]) is a rule too: the graph inputs,
/// everything computed from the sparse map up to the concatenation that
/// hands it to the estimator, and concatenations holding any of those.
pub(super) fn views(
    graph: &Graph,
    fusions: &Fusions,
    b: &mut Builder,
) -> Result<Vec<Option<View>>, GpuError> {
    let n = graph.nodes().len();
    let mut wide = vec![false; n];
    for (id, node) in graph.iter() {
        wide[id.index()] = match node.op {
            Op::Input(_) => true,
            Op::Concat => node.inputs.iter().any(|i| wide[i.index()]),
            _ => node.inputs.iter().any(|&i| {
                wide[i.index()]
                    && graph.node(i).op != Op::Concat
                    && graph.node(i).op != Op::Input(Input::Image)
            }),
        };
    }
    // Concatenations from last to first, so that a member's parent is known.
    let mut parent: Vec<Option<(NodeId, usize)>> = vec![None; n];
    for (id, node) in graph.iter().rev() {
        if node.op != Op::Concat {
            continue;
        }
        let mut channel = 0;
        for &input in &node.inputs {
            if parent[input.index()].is_none() && !writes_own_tensor(&graph.node(input).op) {
                parent[input.index()] = Some((id, channel));
            }
            channel += graph.node(input).shape.channels;
        }
    }
    let in_accf =
        |id: NodeId| fusions.head[id.index()].is_some() || fusions.tail[id.index()].is_some();
    let mut views: Vec<Option<View>> = vec![None; n];
    for (id, node) in graph.iter().rev() {
        if fusions.hidden[id.index()] || in_accf(id) {
            continue;
        }
        views[id.index()] = Some(match parent[id.index()] {
            Some((p, offset)) => {
                let pv = views[p.index()].expect("a concatenation is placed before its inputs");
                View {
                    tensor: pv.tensor,
                    channel: pv.channel + offset,
                }
            }
            None => {
                let s = node.shape;
                let t = if wide[id.index()] {
                    b.wide(node.name.clone(), s.channels, s.height, s.width)
                } else {
                    b.tensor(node.name.clone(), s.channels, s.height, s.width)
                };
                View {
                    tensor: t,
                    channel: 0,
                }
            }
        });
    }
    Ok(views)
}

impl Builder<'_> {
    /// Places the tensors by liveness and resolves every dispatch's constants.
    pub(super) fn finish(
        self,
        io: IoLayout,
        alias: bool,
        storage_bytes: usize,
        accf_elements: usize,
        steps: Vec<Step>,
    ) -> Plan {
        // Liveness: a tensor lives from the first to the last dispatch touching it.
        let mut life: Vec<Option<(usize, usize)>> = vec![None; self.defs.len()];
        for (i, p) in self.pending.iter().enumerate() {
            for &t in &p.tensors {
                let l = life[t].get_or_insert((i, i));
                l.1 = i;
            }
        }
        let lifetimes: Vec<Lifetime> = self
            .defs
            .iter()
            .zip(&life)
            .map(|(d, l)| {
                let (first, last) = l.expect("every tensor is used");
                Lifetime {
                    size: 2 * d.item() * if d.wide { 4 / storage_bytes } else { 1 },
                    first,
                    last,
                }
            })
            .collect();
        let (offsets, act_elements) = memory::place(&lifetimes, alias);
        let (_, unaliased_elements) = memory::place(&lifetimes, false);
        let placed = Placed {
            defs: &self.defs,
            offsets: &offsets,
            storage_bytes,
        };
        let dispatches = self
            .pending
            .iter()
            .map(|p| Dispatch {
                name: p.name.clone(),
                spec: (p.spec)(&placed),
                groups: p.groups,
                batch: p.batch,
                only_pp: p.only_pp,
                fp32_math: p.fp32_math,
                window: p.window,
                indirect: p.indirect,
            })
            .collect();
        let tensors = self
            .defs
            .iter()
            .enumerate()
            .map(|(i, d)| TensorInfo {
                name: d.name.clone(),
                offset: placed.at(i, 0) as usize,
                channels: d.channels,
                height: d.h,
                width: d.w,
                wide: d.wide,
            })
            .collect();
        Plan {
            dispatches,
            steps,
            act_elements,
            unaliased_elements,
            weights: self.pack.packed,
            weights32: self.pack.packed32,
            io,
            accf_elements,
            tensors,
        }
    }
}
