//! Graph utilities on dense node indices `0..n`: union–find, connected components and
//! Kruskal's maximum spanning forest (the "networkx Kruskal" of reference-notes.md §30).

/// Disjoint-set forest with path halving and union by size.
#[derive(Debug, Clone)]
pub struct UnionFind {
    parent: Vec<usize>,
    size: Vec<usize>,
}

impl UnionFind {
    pub fn new(n: usize) -> Self {
        Self { parent: (0..n).collect(), size: vec![1; n] }
    }

    pub fn len(&self) -> usize {
        self.parent.len()
    }

    pub fn is_empty(&self) -> bool {
        self.parent.is_empty()
    }

    pub fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] != x {
            self.parent[x] = self.parent[self.parent[x]];
            x = self.parent[x];
        }
        x
    }

    /// Joins the sets of `a` and `b`; true if they were different.
    pub fn union(&mut self, a: usize, b: usize) -> bool {
        let (mut ra, mut rb) = (self.find(a), self.find(b));
        if ra == rb {
            return false;
        }
        if self.size[ra] < self.size[rb] {
            std::mem::swap(&mut ra, &mut rb);
        }
        self.parent[rb] = ra;
        self.size[ra] += self.size[rb];
        true
    }
}

/// Connected components of the graph on `0..n` with the given undirected edges.
///
/// Components are sorted by size (largest first, ties by smallest node); nodes inside a
/// component ascend. Isolated nodes are singleton components.
pub fn connected_components(n: usize, edges: impl IntoIterator<Item = (usize, usize)>) -> Vec<Vec<usize>> {
    let mut uf = UnionFind::new(n);
    for (a, b) in edges {
        uf.union(a, b);
    }
    let mut by_root: Vec<Vec<usize>> = vec![Vec::new(); n];
    for v in 0..n {
        let r = uf.find(v);
        by_root[r].push(v);
    }
    let mut comps: Vec<Vec<usize>> = by_root.into_iter().filter(|c| !c.is_empty()).collect();
    comps.sort_by(|a, b| b.len().cmp(&a.len()).then(a[0].cmp(&b[0])));
    comps
}

/// Groups of parts joined one pair at a time, each with the links that joined it: the
/// bookkeeping of the stitching steps of rotation and similarity averaging.
#[derive(Debug, Clone)]
pub(crate) struct PartGroups<L> {
    groups: Vec<(Vec<usize>, Vec<L>)>,
}

impl<L> PartGroups<L> {
    /// One group per part.
    pub(crate) fn new(num_parts: usize) -> Self {
        Self { groups: (0..num_parts).map(|p| (vec![p], Vec::new())).collect() }
    }

    /// Moves group `y` (its parts and links) into group `x`, with the `links` that joined them.
    pub(crate) fn merge(&mut self, x: usize, y: usize, links: impl IntoIterator<Item = L>) {
        let (parts, moved) = std::mem::take(&mut self.groups[y]);
        self.groups[x].0.extend(parts);
        self.groups[x].1.extend(moved);
        self.groups[x].1.extend(links);
    }

    /// The non-empty groups: part indices ascending, with their links.
    pub(crate) fn into_groups(self) -> Vec<(Vec<usize>, Vec<L>)> {
        self.groups
            .into_iter()
            .filter(|(g, _)| !g.is_empty())
            .map(|(mut g, l)| {
                g.sort_unstable();
                (g, l)
            })
            .collect()
    }
}

/// A weighted undirected edge `(a, b, weight)`; `id` is returned with the chosen tree edges.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WeightedEdge {
    pub a: usize,
    pub b: usize,
    pub weight: f64,
    pub id: usize,
}

/// Kruskal's maximum spanning forest: edges by descending weight (ties: ascending `id`, so the
/// result is deterministic), kept when they join two trees. Non-finite weights are skipped.
/// Returns the ids of the tree edges.
pub fn maximum_spanning_forest(n: usize, edges: &[WeightedEdge]) -> Vec<usize> {
    let mut order: Vec<&WeightedEdge> = edges.iter().filter(|e| e.weight.is_finite() && e.a != e.b).collect();
    order.sort_by(|x, y| y.weight.total_cmp(&x.weight).then(x.id.cmp(&y.id)));
    let mut uf = UnionFind::new(n);
    let mut out = Vec::with_capacity(n.saturating_sub(1));
    for e in order {
        if uf.union(e.a, e.b) {
            out.push(e.id);
        }
    }
    out
}

/// Adjacency lists `(neighbour, edge id)` of a forest given by its edges.
pub fn forest_adjacency(n: usize, edges: &[WeightedEdge], tree: &[usize]) -> Vec<Vec<(usize, usize)>> {
    let by_id: std::collections::HashMap<usize, &WeightedEdge> = edges.iter().map(|e| (e.id, e)).collect();
    let mut adj = vec![Vec::new(); n];
    for id in tree {
        if let Some(e) = by_id.get(id) {
            adj[e.a].push((e.b, e.id));
            adj[e.b].push((e.a, e.id));
        }
    }
    adj
}

/// Breadth-first order of the tree containing `root`: `(node, parent, edge id)` with the root
/// first (its parent and edge are `None`).
pub fn bfs_tree_order(adj: &[Vec<(usize, usize)>], root: usize) -> Vec<(usize, Option<(usize, usize)>)> {
    let mut seen = vec![false; adj.len()];
    let mut out = vec![(root, None)];
    seen[root] = true;
    let mut head = 0;
    while head < out.len() {
        let u = out[head].0;
        head += 1;
        for &(v, id) in &adj[u] {
            if !seen[v] {
                seen[v] = true;
                out.push((v, Some((u, id))));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn components_sorted_by_size() {
        let comps = connected_components(7, [(0, 1), (2, 3), (3, 4), (5, 5)]);
        assert_eq!(comps, vec![vec![2, 3, 4], vec![0, 1], vec![5], vec![6]]);
    }

    #[test]
    fn kruskal_prefers_heavy_edges() {
        let e = |a, b, weight, id| WeightedEdge { a, b, weight, id };
        // Triangle 0-1-2 plus a pendant 3: the light edge 0-2 must be left out.
        let edges = [e(0, 1, 0.9, 0), e(1, 2, 0.8, 1), e(0, 2, 0.1, 2), e(2, 3, 0.5, 3), e(1, 3, f64::NAN, 4)];
        let mut tree = maximum_spanning_forest(4, &edges);
        tree.sort();
        assert_eq!(tree, vec![0, 1, 3]);
        let adj = forest_adjacency(4, &edges, &tree);
        let order = bfs_tree_order(&adj, 3);
        assert_eq!(order[0], (3, None));
        assert_eq!(order.len(), 4);
        assert_eq!(order[1], (2, Some((3, 3))));
    }

    #[test]
    fn union_find_reports_merges() {
        let mut uf = UnionFind::new(4);
        assert!(uf.union(0, 1));
        assert!(!uf.union(1, 0));
        assert!(uf.union(2, 3));
        assert!(uf.union(0, 3));
        assert_eq!(uf.find(2), uf.find(1));
        assert_eq!(uf.len(), 4);
    }
}
