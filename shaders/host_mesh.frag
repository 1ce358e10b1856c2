#version 450
// The embedding example's opaque mesh: one flat colour.

layout(push_constant) uniform MeshPush {
    mat4 view_proj;
    vec4 color;
} pc;

layout(location = 0) out vec4 out_color;

void main() {
    out_color = pc.color;
}
