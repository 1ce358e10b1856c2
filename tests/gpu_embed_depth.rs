//! The embedding example's host (colour + depth, its own opaque mesh, the volume in the
//! same pass): where the mesh lies in front of the volume the pixels are exactly the
//! mesh's colour (the slices are depth-tested against the host's depth), everywhere
//! else they equal a volume-only frame of the same host; validation stays silent.

mod gpu_common;

#[path = "../examples/embed_host.rs"]
#[allow(dead_code)]
mod embed_host;

use embed_host::{BoxPlace, Frame, MESH_RGBA, render};

#[test]
fn host_mesh_occludes_the_volume_and_the_rest_matches_volume_only() {
    let ctx = gpu_common::context();
    let frame = |mesh, volume| Frame {
        width: 96,
        height: 88,
        scale: 0.2,
        mesh,
        volume,
    };
    let mesh_only = render(&ctx, &frame(BoxPlace::Front, false)).expect("mesh only");
    let volume_only = render(&ctx, &frame(BoxPlace::None, true)).expect("volume only");
    let both = render(&ctx, &frame(BoxPlace::Front, true)).expect("mesh and volume");
    let (mut covered, mut behind_visible) = (0, 0);
    for ((m, v), b) in mesh_only
        .pixels()
        .zip(volume_only.pixels())
        .zip(both.pixels())
    {
        if m.0 == MESH_RGBA {
            covered += 1;
            // The volume is visible there without the mesh, and hidden with it.
            if v.0[..3].iter().any(|&c| c > 8) {
                behind_visible += 1;
            }
            assert_eq!(b.0, MESH_RGBA, "a slice was drawn over the opaque mesh");
        } else {
            assert_eq!(
                b.0, v.0,
                "outside the mesh the frame differs from volume-only"
            );
        }
    }
    assert!(covered > 100, "the mesh covers {covered} pixels");
    assert!(
        behind_visible > 50,
        "nothing of the volume lies behind the mesh"
    );
    gpu_common::finish(ctx);
}
