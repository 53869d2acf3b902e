//! Optimal one-to-one assignment (the Hungarian method, Kuhn-Munkres with potentials, O(n² m)),
//! with gating: pairs costlier than a limit are never matched.

/// For each row of `cost` (rows x columns, any shape), the column it is assigned to, minimising the
/// total cost over pairs whose cost is at most `max_cost`; rows left without an admissible column
/// get `None`. Non-finite costs are inadmissible.
pub fn assign_min_cost(cost: &[Vec<f64>], max_cost: f64) -> Vec<Option<usize>> {
    let rows = cost.len();
    let columns = cost.first().map_or(0, Vec::len);
    if rows == 0 || columns == 0 {
        return vec![None; rows];
    }
    // Inadmissible pairs get a cost above any sum of admissible ones, so they are used only when
    // nothing else is left, and are dropped afterwards.
    let admissible_sum: f64 = cost
        .iter()
        .flatten()
        .filter(|c| c.is_finite() && **c <= max_cost)
        .map(|c| c.abs())
        .sum();
    let forbidden = 2.0 * admissible_sum + 1.0;
    let value = |r: usize, c: usize| {
        let v = cost[r].get(c).copied().unwrap_or(f64::INFINITY);
        if v.is_finite() && v <= max_cost {
            v
        } else {
            forbidden
        }
    };
    let transposed = rows > columns;
    let (n, m) = if transposed {
        (columns, rows)
    } else {
        (rows, columns)
    };
    let a = |i: usize, j: usize| if transposed { value(j, i) } else { value(i, j) };

    // 1-based arrays as in the classic formulation; p[j] = row matched to column j (0 = none).
    let mut u = vec![0.0; n + 1];
    let mut v = vec![0.0; m + 1];
    let mut p = vec![0usize; m + 1];
    let mut way = vec![0usize; m + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        let mut min_v = vec![f64::INFINITY; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = f64::INFINITY;
            let mut j1 = 0;
            for j in 1..=m {
                if !used[j] {
                    let current = a(i0 - 1, j - 1) - u[i0] - v[j];
                    if current < min_v[j] {
                        min_v[j] = current;
                        way[j] = j0;
                    }
                    if min_v[j] < delta {
                        delta = min_v[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=m {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    min_v[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut result = vec![None; rows];
    for (j, &row) in p.iter().enumerate().skip(1) {
        if row == 0 {
            continue;
        }
        let (r, c) = if transposed {
            (j - 1, row - 1)
        } else {
            (row - 1, j - 1)
        };
        let v = cost[r][c];
        if v.is_finite() && v <= max_cost {
            result[r] = Some(c);
        }
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute_force(cost: &[Vec<f64>]) -> f64 {
        fn go(cost: &[Vec<f64>], row: usize, used: &mut Vec<bool>) -> f64 {
            if row == cost.len() {
                return 0.0;
            }
            let mut best = f64::INFINITY;
            for c in 0..cost[row].len() {
                if !used[c] {
                    used[c] = true;
                    best = best.min(cost[row][c] + go(cost, row + 1, used));
                    used[c] = false;
                }
            }
            best
        }
        go(cost, 0, &mut vec![false; cost[0].len()])
    }

    #[test]
    fn matches_brute_force_on_square_and_rectangular_costs() {
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (state >> 33) as f64 / (1u64 << 31) as f64
        };
        for (rows, columns) in [(4, 4), (3, 5), (5, 6), (6, 6)] {
            let cost: Vec<Vec<f64>> = (0..rows)
                .map(|_| (0..columns).map(|_| next() * 10.0).collect())
                .collect();
            let assignment = assign_min_cost(&cost, f64::INFINITY);
            let total: f64 = assignment
                .iter()
                .enumerate()
                .map(|(r, c)| cost[r][c.expect("all assigned")])
                .sum();
            assert!((total - brute_force(&cost)).abs() < 1e-9, "{rows}x{columns}");
        }
        // More rows than columns: two rows stay unassigned; gating drops the expensive pair.
        let tall = vec![vec![1.0, 9.0], vec![9.0, 1.0], vec![0.5, 8.0], vec![7.0, 6.0]];
        let assignment = assign_min_cost(&tall, 5.0);
        assert_eq!(assignment, vec![None, Some(1), Some(0), None]);
    }
}
