//! Which nodes the factors tie to an anchor, found by a search over the factor graph (union-find)
//! rather than by a factorisation that fails: a node in a component with no fixed node and no
//! unary factor (position, prior) has a free gauge, and its normal equations are singular.

use super::factor::Factor;

/// Union-find over nodes with an "anchored" flag per component.
#[derive(Clone, Debug, Default)]
pub struct Components {
    parent: Vec<u32>,
    anchored: Vec<bool>,
}

impl Components {
    /// Grows to `n` nodes, each its own component.
    pub fn resize(&mut self, n: usize) {
        while self.parent.len() < n {
            self.parent.push(self.parent.len() as u32);
            self.anchored.push(false);
        }
    }

    pub fn find(&mut self, mut a: usize) -> usize {
        while self.parent[a] as usize != a {
            let p = self.parent[a] as usize;
            self.parent[a] = self.parent[p];
            a = p;
        }
        a
    }

    pub fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            self.parent[ra] = rb as u32;
            self.anchored[rb] |= self.anchored[ra];
        }
    }

    pub fn anchor(&mut self, a: usize) {
        let r = self.find(a);
        self.anchored[r] = true;
    }

    pub fn is_anchored(&mut self, a: usize) -> bool {
        let r = self.find(a);
        self.anchored[r]
    }

    /// The components of `n` nodes under `factors`, anchored by `fixed` nodes and, when
    /// `unary_anchors`, by the nodes of unary factors.
    pub fn of(n: usize, fixed: &[bool], factors: &[Factor], unary_anchors: bool) -> Self {
        let mut c = Self::default();
        c.resize(n);
        for f in factors {
            c.add_factor(f, unary_anchors);
        }
        for (k, &f) in fixed.iter().enumerate() {
            if f {
                c.anchor(k);
            }
        }
        c
    }

    pub fn add_factor(&mut self, f: &Factor, unary_anchors: bool) {
        match f.nodes() {
            (a, Some(b)) => self.union(a.0, b.0),
            (a, None) if unary_anchors => self.anchor(a.0),
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::graph::{NodeId, Pose};
    use nalgebra::{Matrix3, Matrix6, Vector3};

    #[test]
    fn a_component_is_anchored_by_a_fixed_node_or_a_unary_factor() {
        let b = |i, j| Factor::between(NodeId(i), NodeId(j), Pose::identity(), Matrix6::identity());
        let pos = Factor::position(
            NodeId(4),
            Vector3::zeros(),
            Vector3::zeros(),
            Matrix3::identity(),
        );
        let factors = [b(0, 1), b(1, 2), b(3, 4), pos];
        let fixed = [true, false, false, false, false, false];
        let mut c = Components::of(6, &fixed, &factors, true);
        assert!(c.is_anchored(2) && c.is_anchored(3));
        assert!(!c.is_anchored(5));
        let mut c = Components::of(6, &fixed, &factors, false);
        assert!(c.is_anchored(2) && !c.is_anchored(3));
    }
}
