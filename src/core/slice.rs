//! View-aligned slice polygons per brick (SPEC §7), made with a generated edge table.

/// One vertex of a slice polygon: world position and atlas texture coordinate
/// (normalised, at sample centres of the brick's atlas region).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct SliceVertex {
    pub position: [f32; 3],
    pub texcoord: [f32; 3],
}

/// A run of consecutive triangles that sample the same atlas.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct DrawRange {
    pub atlas: u32,
    pub first_vertex: u32,
    pub vertex_count: u32,
}

/// Triangle-list slice geometry for one view, back to front.
#[derive(Clone, Debug, Default)]
pub struct SliceGeometry {
    pub vertices: Vec<SliceVertex>,
    pub draws: Vec<DrawRange>,
    /// Distinct slice planes that produced at least one polygon.
    pub slices: u32,
    /// Polygons emitted (each 3–6 vertices before triangulation).
    pub polygons: u32,
    /// Slice spacing in world units.
    pub spacing: f32,
}
