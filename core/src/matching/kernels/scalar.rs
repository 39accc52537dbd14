//! Portable kernel: one dot product at a time over the unpadded rows.

use super::super::top2::Top2;
use super::super::{ColumnTop2, PreparedDescriptors};

pub(super) fn sweep(
    a: &PreparedDescriptors,
    b: &PreparedDescriptors,
    row_begin: usize,
    out: &mut [Top2],
    cols: &mut ColumnTop2,
) {
    let row_end = (row_begin + out.len()).min(a.num);
    for i in row_begin..row_end {
        let ra = a.row(i);
        let mut top = Top2::EMPTY;
        for j in 0..b.num {
            let d: i32 = ra.iter().zip(b.row(j)).map(|(&x, &y)| x as i32 * y as i32).sum();
            top.push(d, j as u32);
            let mut c = cols.get(j);
            c.push(d, i as u32);
            cols.best[j] = c.best;
            cols.second[j] = c.second;
            cols.index[j] = c.index as i32;
        }
        out[i - row_begin] = top;
    }
}
