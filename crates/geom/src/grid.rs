//! Voxel-grid subsampling with GeoTransformer's exact semantics (SPEC §2.2): per cloud, origin
//! `floor(min · f32(1/v)) · v`, key `ix + nx·iy + nx·ny·iz` (u64, wrapping), f32 sums in input order
//! times `f32(1/count)`. The output order is either the reference's (the iteration order of a
//! libstdc++ `unordered_map`, emulated; shared/ref/README.md §6.1) or ascending voxel key.

use crate::primes::PRIME_LIST;
use std::collections::HashMap;

/// Order of the output voxels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VoxelOrder {
    /// Bit-identical to the official C++ extension built with libstdc++ (default: keeps GEO parity
    /// through every tie-broken decision downstream).
    #[default]
    Reference,
    /// Ascending voxel key: canonical, independent of any standard library.
    Sorted,
}

/// Barycentres of the occupied voxels of one cloud.
pub fn grid_subsample(points: &[[f32; 3]], voxel_size: f32, order: VoxelOrder) -> Vec<[f32; 3]> {
    if points.is_empty() {
        return Vec::new();
    }
    let v = voxel_size;
    let mut lo = points[0];
    let mut hi = points[0];
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let inv = (1.0f64 / v as f64) as f32;
    let origin = [(lo[0] * inv).floor() * v, (lo[1] * inv).floor() * v, (lo[2] * inv).floor() * v];
    // C++ casts float → size_t; values are small and non-negative except the rare −1 from origin
    // rounding, which the cast (cvttss2si) wraps to 2^64 − 1.
    let to_index = |f: f32| (f as i64) as u64;
    let nx = to_index(((hi[0] - origin[0]) / v).floor() + 1.0);
    let ny = to_index(((hi[1] - origin[1]) / v).floor() + 1.0);
    let key_of = |p: &[f32; 3]| {
        let ix = to_index(((p[0] - origin[0]) / v).floor());
        let iy = to_index(((p[1] - origin[1]) / v).floor());
        let iz = to_index(((p[2] - origin[2]) / v).floor());
        ix.wrapping_add(nx.wrapping_mul(iy)).wrapping_add(nx.wrapping_mul(ny).wrapping_mul(iz))
    };
    let mut slot: HashMap<u64, u32> = HashMap::with_capacity(points.len() / 4 + 16);
    let mut keys: Vec<u64> = Vec::new();
    let mut sums: Vec<[f32; 3]> = Vec::new();
    let mut counts: Vec<u32> = Vec::new();
    for p in points {
        let key = key_of(p);
        let i = *slot.entry(key).or_insert_with(|| {
            keys.push(key);
            sums.push([0.0; 3]);
            counts.push(0);
            (keys.len() - 1) as u32
        }) as usize;
        let s = &mut sums[i];
        s[0] += p[0];
        s[1] += p[1];
        s[2] += p[2];
        counts[i] += 1;
    }
    let perm: Vec<usize> = match order {
        VoxelOrder::Reference => unordered_map_order(&keys),
        VoxelOrder::Sorted => {
            let mut p: Vec<usize> = (0..keys.len()).collect();
            p.sort_unstable_by_key(|&i| keys[i]);
            p
        }
    };
    perm.into_iter()
        .map(|i| {
            let f = (1.0f64 / counts[i] as f64) as f32;
            [sums[i][0] * f, sums[i][1] * f, sums[i][2] * f]
        })
        .collect()
}

/// Subsamples a stacked batch (`lengths` consecutive clouds) cloud by cloud.
pub fn grid_subsample_stacked(
    points: &[[f32; 3]],
    lengths: &[usize],
    voxel_size: f32,
    order: VoxelOrder,
) -> (Vec<[f32; 3]>, Vec<usize>) {
    let mut out = Vec::new();
    let mut out_lengths = Vec::with_capacity(lengths.len());
    let mut start = 0;
    for &n in lengths {
        let s = grid_subsample(&points[start..start + n], voxel_size, order);
        out_lengths.push(s.len());
        out.extend(s);
        start += n;
    }
    (out, out_lengths)
}

const NIL: u32 = u32::MAX;
const BEFORE_BEGIN: u32 = u32::MAX - 1;

/// Iteration order of a libstdc++ `std::unordered_map<size_t, _>` after inserting `keys` (distinct,
/// in this order): identity hash, prime rehash policy with max load factor 1, nodes in one singly
/// linked list, each bucket pointing at the node before its first.
fn unordered_map_order(keys: &[u64]) -> Vec<usize> {
    let n = keys.len();
    let mut next = vec![NIL; n];
    let mut head = NIL;
    let mut buckets: Vec<u32> = vec![NIL; 1];
    let mut next_resize: u64 = 0;

    let next_bkt = |want: u64, next_resize: &mut u64| -> u64 {
        const FAST: [u64; 14] = [2, 2, 2, 3, 5, 5, 7, 7, 11, 11, 11, 11, 13, 13];
        if want < FAST.len() as u64 {
            if want == 0 {
                return 1;
            }
            *next_resize = FAST[want as usize];
            return FAST[want as usize];
        }
        let last = PRIME_LIST.len() - 2; // lower_bound over [6, n_primes - 1)
        let slice = &PRIME_LIST[6..last];
        let idx = 6 + slice.partition_point(|&p| p < want);
        if idx == last {
            *next_resize = u64::MAX;
        } else {
            *next_resize = PRIME_LIST[idx];
        }
        PRIME_LIST[idx]
    };

    for (node, &key) in keys.iter().enumerate() {
        let node = node as u32;
        let n_elt = node as u64;
        let n_bkt = buckets.len() as u64;
        // _M_need_rehash(n_bkt, n_elt, 1)
        if n_elt + 1 > next_resize {
            let min_bkts = (n_elt + 1).max(if next_resize == 0 { 11 } else { 0 });
            if min_bkts >= n_bkt {
                let count = next_bkt((min_bkts + 1).max(n_bkt * 2), &mut next_resize);
                // _M_rehash_aux(count, unique keys)
                let mut nb = vec![NIL; count as usize];
                let mut p = head;
                head = NIL;
                let mut bbegin_bkt = 0usize;
                while p != NIL {
                    let after = next[p as usize];
                    let b = (keys[p as usize] % count) as usize;
                    if nb[b] == NIL {
                        next[p as usize] = head;
                        head = p;
                        nb[b] = BEFORE_BEGIN;
                        if next[p as usize] != NIL {
                            nb[bbegin_bkt] = p;
                        }
                        bbegin_bkt = b;
                    } else {
                        let before = nb[b];
                        let slot = if before == BEFORE_BEGIN { &mut head } else { &mut next[before as usize] };
                        let old = *slot;
                        *slot = p;
                        next[p as usize] = old;
                    }
                    p = after;
                }
                buckets = nb;
            } else {
                next_resize = n_bkt;
            }
        }
        // _M_insert_bucket_begin
        let bc = buckets.len() as u64;
        let b = (key % bc) as usize;
        if buckets[b] != NIL {
            let before = buckets[b];
            let old = if before == BEFORE_BEGIN { head } else { next[before as usize] };
            next[node as usize] = old;
            if before == BEFORE_BEGIN {
                head = node;
            } else {
                next[before as usize] = node;
            }
        } else {
            next[node as usize] = head;
            head = node;
            let after = next[node as usize];
            if after != NIL {
                buckets[(keys[after as usize] % bc) as usize] = node;
            }
            buckets[b] = BEFORE_BEGIN;
        }
    }
    let mut out = Vec::with_capacity(n);
    let mut p = head;
    while p != NIL {
        out.push(p as usize);
        p = next[p as usize];
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn barycentres_of_a_grid() {
        let pts = [[0.01f32, 0.01, 0.01], [0.03, 0.03, 0.03], [0.15, 0.01, 0.01]];
        let s = grid_subsample(&pts, 0.1, VoxelOrder::Sorted);
        assert_eq!(s.len(), 2);
        assert!((s[0][0] - 0.02).abs() < 1e-7);
        assert_eq!(s[1], [0.15, 0.01, 0.01]);
    }

    #[test]
    fn reference_order_is_a_permutation() {
        let pts: Vec<[f32; 3]> =
            (0..500).map(|i| [(i % 17) as f32 * 0.3, (i % 7) as f32 * 0.2, (i / 50) as f32 * 0.1]).collect();
        let mut a = grid_subsample(&pts, 0.25, VoxelOrder::Reference);
        let mut b = grid_subsample(&pts, 0.25, VoxelOrder::Sorted);
        let key = |p: &[f32; 3]| (p[0].to_bits(), p[1].to_bits(), p[2].to_bits());
        a.sort_by_key(key);
        b.sort_by_key(key);
        assert_eq!(a, b);
    }

    #[test]
    fn small_map_orders_match_libstdcxx() {
        // Hand-traced: the first insert allocates 13 buckets. 3 → [3]; 5 (empty bucket) goes to the
        // front → [5, 3] and bucket 3 now starts after node 5; 16 (bucket 3) goes after 5 → [5, 16, 3].
        assert_eq!(unordered_map_order(&[3, 5, 16]), vec![1, 2, 0]);
    }
}
