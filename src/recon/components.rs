//! Connected components of a triangle mesh: the scan keeps its largest piece, dropping the
//! specks that isolated noisy readings leave in the volume (the mesh half of the head cut;
//! the depth-map half is [`super::head_cut`]).

use super::mesh::Mesh;

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let next = parent[parent[i as usize] as usize];
        parent[i as usize] = next;
        i = next;
    }
    i
}

/// The largest edge-connected component (by triangle count), vertices renumbered, colours
/// kept. A mesh with no triangles is returned empty.
pub fn largest_component(mesh: &Mesh) -> Mesh {
    let n = mesh.positions.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    for t in &mesh.triangles {
        let a = find(&mut parent, t[0]);
        for &v in &t[1..] {
            let b = find(&mut parent, v);
            if a != b {
                parent[b as usize] = a;
            }
        }
    }
    let mut count = vec![0usize; n];
    for t in &mesh.triangles {
        let root = find(&mut parent, t[0]);
        count[root as usize] += 1;
    }
    let Some(best) = (0..n).max_by_key(|&i| count[i]).filter(|&i| count[i] > 0) else {
        return Mesh::default();
    };
    let mut remap = vec![u32::MAX; n];
    let mut out = Mesh {
        colors: mesh.colors.as_ref().map(|_| Vec::new()),
        ..Mesh::default()
    };
    for t in &mesh.triangles {
        if find(&mut parent, t[0]) as usize != best {
            continue;
        }
        let mapped = t.map(|v| {
            if remap[v as usize] == u32::MAX {
                remap[v as usize] = out.positions.len() as u32;
                out.positions.push(mesh.positions[v as usize]);
                if let (Some(dst), Some(src)) = (out.colors.as_mut(), mesh.colors.as_ref()) {
                    dst.push(src[v as usize]);
                }
            }
            remap[v as usize]
        });
        out.triangles.push(mapped);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_the_bigger_piece_with_its_colours() {
        let mesh = Mesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [1.0, 1.0, 0.0],
                [5.0, 5.0, 5.0],
                [6.0, 5.0, 5.0],
                [5.0, 6.0, 5.0],
            ],
            colors: Some((0..7).map(|i| [i as u8; 3]).collect()),
            triangles: vec![[4, 5, 6], [0, 1, 2], [1, 3, 2]],
        };
        let big = largest_component(&mesh);
        big.validate().unwrap();
        assert_eq!(big.triangles.len(), 2);
        assert_eq!(big.positions.len(), 4);
        assert_eq!(big.colors.as_ref().unwrap()[3], [3; 3]);
        assert!(largest_component(&Mesh::default()).positions.is_empty());
    }
}
