#version 330 core
// One instanced screen-space quad per limb (a segment a-b) or joint (a == b). The quad is sized
// in pixels so the fragment stage can draw an exact anti-aliased capsule with a glow halo.
in vec2 in_corner;          // (-1|1 along the segment, -1|1 across it)
in vec3 in_a;               // segment start, world metres
in vec3 in_b;               // segment end, world metres
in float in_radius;         // world metres
in vec3 in_color;

uniform mat4 u_view_proj;
uniform vec2 u_viewport;    // pixels
uniform float u_focal_px;   // projection[1][1] * height / 2: pixels per metre at view depth 1
uniform float u_glow_px;    // halo width in pixels, already widened by the beat pulse

flat out vec2 v_a_px;
flat out vec2 v_b_px;
flat out float v_radius_px;
flat out vec3 v_color;

vec2 to_pixels(vec4 clip) {
    return (clip.xy / clip.w * 0.5 + 0.5) * u_viewport;
}

void main() {
    vec4 clip_a = u_view_proj * vec4(in_a, 1.0);
    vec4 clip_b = u_view_proj * vec4(in_b, 1.0);
    clip_a.w = max(clip_a.w, 1e-3);
    clip_b.w = max(clip_b.w, 1e-3);
    vec2 a_px = to_pixels(clip_a);
    vec2 b_px = to_pixels(clip_b);
    float radius_px = max(in_radius * u_focal_px * 2.0 / (clip_a.w + clip_b.w), 1.0);

    vec2 along = b_px - a_px;
    float len = length(along);
    vec2 dir = len > 1e-4 ? along / len : vec2(1.0, 0.0);
    vec2 across = vec2(-dir.y, dir.x);
    float extent = radius_px + u_glow_px + 1.5;
    vec2 end = in_corner.x < 0.0 ? a_px : b_px;
    vec2 corner_px = end + (dir * in_corner.x + across * in_corner.y) * extent;

    v_a_px = a_px;
    v_b_px = b_px;
    v_radius_px = radius_px;
    v_color = in_color;
    gl_Position = vec4(corner_px / u_viewport * 2.0 - 1.0, 0.0, 1.0);
}
