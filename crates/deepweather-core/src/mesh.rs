//! Meshes for output: the voxel surface (faces between occupied and empty cells, at the
//! voxels' displaced positions, one mesh per material) and a binary glTF writer.
//!
//! Axis convention of every exported file: glTF is Y-up, metres, with the exterior face of
//! the patch at z = 0 facing +Z (patch depth z maps to glTF −z); x across, y up.

use std::io::Write;

use crate::error::OutputError;
use crate::lattice::{Lattice, EMPTY};
use crate::material::{MaterialId, MATERIAL_COUNT};
use crate::voxel::{VoxelSet, FALLEN};

/// Triangles of one material.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MaterialMesh {
    pub material: Option<MaterialId>,
    pub name: String,
    /// Vertex positions, glTF axes, m.
    pub positions: Vec<[f32; 3]>,
    pub normals: Vec<[f32; 3]>,
    pub indices: Vec<u32>,
}

/// Base colour (linear RGB) and metalness/roughness of each material in glTF output.
pub fn material_look(m: MaterialId) -> ([f32; 3], f32, f32) {
    match m {
        MaterialId::LimePlaster => ([0.80, 0.76, 0.66], 0.0, 0.9),
        MaterialId::CementPlaster => ([0.62, 0.62, 0.60], 0.0, 0.9),
        MaterialId::Brick => ([0.50, 0.16, 0.08], 0.0, 0.85),
        MaterialId::Mortar => ([0.68, 0.65, 0.58], 0.0, 0.95),
        MaterialId::Concrete => ([0.52, 0.52, 0.50], 0.0, 0.9),
        MaterialId::Iron => ([0.25, 0.25, 0.27], 1.0, 0.45),
        MaterialId::Lead => ([0.38, 0.40, 0.44], 1.0, 0.5),
        MaterialId::Wood => ([0.40, 0.25, 0.12], 0.0, 0.8),
        MaterialId::Rust => ([0.40, 0.13, 0.04], 0.2, 0.9),
        MaterialId::Ice => ([0.75, 0.88, 1.00], 0.0, 0.1),
        MaterialId::Space => ([0.0, 0.0, 0.0], 0.0, 1.0),
        MaterialId::Fixed => ([0.35, 0.35, 0.35], 0.0, 0.9),
    }
}

/// Unit corner offsets of the 6 faces, in the order of `OFFSETS[0..6]` (+x, −x, +y, −y, +z, −z),
/// in patch axes; each quad is wound counter-clockwise seen from outside in patch axes.
const FACE_CORNERS: [[[f32; 3]; 4]; 6] = [
    [[1., 0., 0.], [1., 1., 0.], [1., 1., 1.], [1., 0., 1.]],
    [[0., 0., 0.], [0., 0., 1.], [0., 1., 1.], [0., 1., 0.]],
    [[0., 1., 0.], [0., 1., 1.], [1., 1., 1.], [1., 1., 0.]],
    [[0., 0., 0.], [1., 0., 0.], [1., 0., 1.], [0., 0., 1.]],
    [[0., 0., 1.], [1., 0., 1.], [1., 1., 1.], [0., 1., 1.]],
    [[0., 0., 0.], [0., 1., 0.], [1., 1., 0.], [1., 0., 0.]],
];

/// Whether voxel `v`'s face `k` (0..6) is on the surface: the neighbour cell is outside the
/// lattice, empty, holds a fallen, invisible or excluded voxel, or the spring across the face
/// is broken.
#[inline]
fn face_visible(
    lattice: &Lattice,
    voxels: &VoxelSet,
    v: usize,
    k: usize,
    include: &impl Fn(usize) -> bool,
) -> bool {
    if voxels.springs[v] & (1 << k) == 0 {
        return true;
    }
    match lattice.neighbour(voxels.cell[v] as usize, k) {
        None => true,
        Some(n) => {
            let w = lattice.occupancy[n];
            w == EMPTY
                || voxels.flags[w as usize] & FALLEN != 0
                || voxels.material[w as usize] == MaterialId::Space as u8
                || !include(w as usize)
        }
    }
}

/// The voxel surface mesh of the voxels for which `include(v)` holds, one mesh per material
/// present; excluded voxels count as air, so the mesh of any subset is closed. Positions are
/// the displaced voxel centres ± h/2.
pub fn surface_mesh(
    lattice: &Lattice,
    voxels: &VoxelSet,
    include: impl Fn(usize) -> bool,
) -> Vec<MaterialMesh> {
    faces_mesh(
        lattice,
        voxels,
        (0..voxels.len()).filter(|&v| include(v)),
        |v, k| face_visible(lattice, voxels, v, k, &include),
    )
}

/// The surface mesh of the voxels `ids` (any order) as one body: a face is drawn unless the
/// home cell beyond it holds another of `ids`. Works for fallen pieces, whose voxels have left
/// the occupancy grid and lost their springs.
pub fn piece_surface_mesh(lattice: &Lattice, voxels: &VoxelSet, ids: &[u32]) -> Vec<MaterialMesh> {
    let cells: std::collections::HashSet<u32> =
        ids.iter().map(|&v| voxels.cell[v as usize]).collect();
    faces_mesh(
        lattice,
        voxels,
        ids.iter().map(|&v| v as usize),
        |v, k| match lattice.neighbour(voxels.cell[v] as usize, k) {
            None => true,
            Some(n) => !cells.contains(&(n as u32)),
        },
    )
}

/// Quads of the visible faces (`visible(v, k)`, k < 6) of voxels `ids`, one mesh per material.
fn faces_mesh(
    lattice: &Lattice,
    voxels: &VoxelSet,
    ids: impl Iterator<Item = usize>,
    visible: impl Fn(usize, usize) -> bool,
) -> Vec<MaterialMesh> {
    let h = lattice.h as f32;
    let mut meshes: Vec<MaterialMesh> = (0..MATERIAL_COUNT)
        .map(|_| MaterialMesh::default())
        .collect();
    for v in ids {
        let m = voxels.material[v] as usize;
        if m == MaterialId::Space as usize {
            continue;
        }
        let p = voxels.pos[v];
        for (k, corners) in FACE_CORNERS.iter().enumerate() {
            if !visible(v, k) {
                continue;
            }
            let mesh = &mut meshes[m];
            let base = mesh.positions.len() as u32;
            let [dx, dy, dz] = crate::lattice::OFFSETS[k];
            let normal = [dx as f32, dy as f32, -(dz as f32)];
            // Patch → glTF flips z, which mirrors; reverse the winding to stay outward-facing.
            for c in corners.iter().rev() {
                let x = p[0] + (c[0] - 0.5) * h;
                let y = p[1] + (c[1] - 0.5) * h;
                let z = p[2] + (c[2] - 0.5) * h;
                mesh.positions.push([x, y, -z]);
                mesh.normals.push(normal);
            }
            mesh.indices
                .extend_from_slice(&[base, base + 1, base + 2, base, base + 2, base + 3]);
        }
    }
    meshes
        .into_iter()
        .enumerate()
        .filter(|(_, m)| !m.indices.is_empty())
        .map(|(i, mut m)| {
            let id = MaterialId::from_u8(i as u8).expect("material index");
            m.material = Some(id);
            m.name = id.name().to_string();
            m
        })
        .collect()
}

/// Writes `meshes` as one binary glTF 2.0 file: a node and mesh per material, with a PBR
/// material named after it. The binary chunk is streamed to the file from the meshes
/// through a buffer, not assembled in memory.
pub fn write_glb(path: &std::path::Path, meshes: &[MaterialMesh]) -> Result<(), OutputError> {
    let io = |source| OutputError::Io {
        path: path.display().to_string(),
        source,
    };
    let f = std::fs::File::create(path).map_err(io)?;
    let mut w = std::io::BufWriter::with_capacity(1 << 20, f);
    write_glb_to(&mut w, meshes).map_err(io)?;
    w.into_inner().map_err(|e| io(e.into_error()))?;
    Ok(())
}

/// The GLB file of `meshes`, in memory (what [`write_glb`] writes).
pub fn glb_bytes(meshes: &[MaterialMesh]) -> Vec<u8> {
    let mut out = Vec::new();
    write_glb_to(&mut out, meshes).expect("writing to memory");
    out
}

/// Writes the GLB of `meshes` to `w`: the JSON chunk (laid out from the meshes' sizes), then
/// each mesh's positions, normals and indices as little-endian views of the binary chunk.
fn write_glb_to(w: &mut impl Write, meshes: &[MaterialMesh]) -> std::io::Result<()> {
    use serde_json::json;
    let mut offset = 0usize;
    let mut views = Vec::new();
    let mut accessors = Vec::new();
    let mut gl_meshes = Vec::new();
    let mut materials = Vec::new();
    let mut nodes = Vec::new();
    for (mi, m) in meshes.iter().enumerate() {
        // Every value is 4 bytes, so every view starts 4-aligned without padding.
        let mut push_view = |len: usize, target: u32| -> usize {
            views.push(
                json!({"buffer": 0, "byteOffset": offset, "byteLength": len, "target": target}),
            );
            offset += len;
            views.len() - 1
        };
        let pv = push_view(12 * m.positions.len(), 34962);
        let nv = push_view(12 * m.normals.len(), 34962);
        let iv = push_view(4 * m.indices.len(), 34963);
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in &m.positions {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let a = accessors.len();
        accessors.push(json!({"bufferView": pv, "componentType": 5126, "count": m.positions.len(), "type": "VEC3", "min": lo, "max": hi}));
        accessors.push(json!({"bufferView": nv, "componentType": 5126, "count": m.normals.len(), "type": "VEC3"}));
        accessors.push(json!({"bufferView": iv, "componentType": 5125, "count": m.indices.len(), "type": "SCALAR"}));
        let (color, metal, rough) =
            m.material
                .map(material_look)
                .unwrap_or(([0.7, 0.7, 0.7], 0.0, 0.8));
        materials.push(json!({
            "name": m.name,
            "pbrMetallicRoughness": {"baseColorFactor": [color[0], color[1], color[2], 1.0], "metallicFactor": metal, "roughnessFactor": rough}
        }));
        gl_meshes.push(json!({"name": m.name, "primitives": [{"attributes": {"POSITION": a, "NORMAL": a + 1}, "indices": a + 2, "material": mi}]}));
        nodes.push(json!({"name": m.name, "mesh": mi}));
    }
    let bin_len = offset;
    let node_ids: Vec<usize> = (0..nodes.len()).collect();
    let mut doc = json!({
        "asset": {"version": "2.0", "generator": concat!("deepweather ", env!("CARGO_PKG_VERSION")),
                  "extras": {"axes": "Y-up, metres, exterior face at z = 0 facing +Z"}},
        "scene": 0,
        "scenes": [{"nodes": node_ids}],
        "nodes": nodes,
        "meshes": gl_meshes,
        "materials": materials,
        "accessors": accessors,
        "bufferViews": views,
    });
    if bin_len > 0 {
        doc["buffers"] = json!([{"byteLength": bin_len}]);
    }
    let mut js = serde_json::to_vec(&doc).expect("json");
    while !js.len().is_multiple_of(4) {
        js.push(b' ');
    }
    let total = 12 + 8 + js.len() + if bin_len == 0 { 0 } else { 8 + bin_len };
    w.write_all(b"glTF")?;
    w.write_all(&2u32.to_le_bytes())?;
    w.write_all(&(total as u32).to_le_bytes())?;
    w.write_all(&(js.len() as u32).to_le_bytes())?;
    w.write_all(b"JSON")?;
    w.write_all(&js)?;
    if bin_len == 0 {
        return Ok(());
    }
    w.write_all(&(bin_len as u32).to_le_bytes())?;
    w.write_all(b"BIN\0")?;
    for m in meshes {
        write_view(w, m.positions.iter().flatten().map(|f| f.to_le_bytes()))?;
        write_view(w, m.normals.iter().flatten().map(|f| f.to_le_bytes()))?;
        write_view(w, m.indices.iter().map(|i| i.to_le_bytes()))?;
    }
    Ok(())
}

/// Writes a view of 4-byte values.
fn write_view(w: &mut impl Write, values: impl Iterator<Item = [u8; 4]>) -> std::io::Result<()> {
    // In pieces of 16 KiB: one write call per piece, not per value.
    let mut piece = [0u8; 1 << 14];
    let mut n = 0;
    for v in values {
        piece[n..n + 4].copy_from_slice(&v);
        n += 4;
        if n == piece.len() {
            w.write_all(&piece)?;
            n = 0;
        }
    }
    w.write_all(&piece[..n])
}
