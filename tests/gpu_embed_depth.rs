//! The embedding example's host, which owns its instance, device, queue and allocator
//! and lends them to sparsevol (colour + depth, its own opaque mesh, the volume in the
//! same pass): where the mesh lies in front of the volume the pixels are exactly the
//! mesh's colour (the slices are depth-tested against the host's depth), everywhere
//! else they equal a volume-only frame of the same host; a host `VkRenderPass` with a
//! depth attachment gives the same pixels as dynamic rendering. Any message of the
//! host's own debug messenger (validation layer required) fails the test, and the
//! messenger is shown to reach that check.

#[path = "../examples/embed_host.rs"]
#[allow(dead_code)]
mod embed_host;

use embed_host::{BoxPlace, Frame, Host, MESH_RGBA, Pass};

fn host() -> Host {
    match Host::new(true) {
        Ok(h) => h,
        Err(e) => panic!(
            "GPU tests need a Vulkan 1.3 device and the validation layer \
             (Debian: apt-get install libvulkan1 mesa-vulkan-drivers vulkan-validationlayers): {e}"
        ),
    }
}

/// Destroys the host and fails on any message its messenger (or sparsevol's log on the
/// borrowed context) collected, leaks included.
fn finish(host: Host) {
    let m = host.destroy();
    assert!(m.is_empty(), "validation messages:\n{}", m.join("\n"));
}

fn frame(pass: Pass, mesh: BoxPlace, volume: bool) -> Frame {
    Frame {
        pass,
        width: 96,
        height: 88,
        scale: 0.2,
        mesh,
        volume,
    }
}

#[test]
fn host_mesh_occludes_the_volume_and_the_rest_matches_volume_only() {
    let host = host();
    assert!(host.validation);
    let mesh_only = host
        .render(&frame(Pass::Dynamic, BoxPlace::Front, false))
        .expect("mesh only");
    let volume_only = host
        .render(&frame(Pass::Dynamic, BoxPlace::None, true))
        .expect("volume only");
    let both = host
        .render(&frame(Pass::Dynamic, BoxPlace::Front, true))
        .expect("mesh and volume");
    let both_pass = host
        .render(&frame(Pass::RenderPass, BoxPlace::Front, true))
        .expect("mesh and volume in a host render pass");
    let (mut covered, mut behind_visible) = (0, 0);
    for (((m, v), b), p) in mesh_only
        .pixels()
        .zip(volume_only.pixels())
        .zip(both.pixels())
        .zip(both_pass.pixels())
    {
        if m.0 == MESH_RGBA {
            covered += 1;
            // The volume is visible there without the mesh, and hidden with it.
            if v.0[..3].iter().any(|&c| c > 8) {
                behind_visible += 1;
            }
            assert_eq!(b.0, MESH_RGBA, "a slice was drawn over the opaque mesh");
            assert_eq!(
                p.0, MESH_RGBA,
                "render pass: a slice was drawn over the opaque mesh"
            );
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
    assert!(
        both == both_pass,
        "the host render pass with depth gives other pixels than dynamic rendering"
    );
    finish(host);
}

#[test]
fn host_messenger_feeds_the_failure_check() {
    let host = host();
    host.inject_message(c"probe: a validation error");
    let m = host.destroy();
    assert!(
        m.iter().any(|l| l.contains("probe: a validation error")),
        "the host's messenger did not record an injected message: {m:?}"
    );
}
