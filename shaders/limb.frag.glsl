#version 330 core
// Capsule signed distance in pixels: a 1-pixel smooth edge for anti-aliasing, a rounded "tube"
// shade across the width (centre = the exact style colour), an additive neon halo outside, and a
// white flash on the beat. Output is premultiplied: the core covers, the halo only adds light.
flat in vec2 v_a_px;
flat in vec2 v_b_px;
flat in float v_radius_px;
flat in vec3 v_color;

uniform float u_glow_px;
uniform float u_glow_strength;
uniform float u_edge_shade;   // brightness at the rim of the tube (1 = flat)
uniform float u_flash;        // 0..1 beat flash towards white
uniform float u_opacity;      // 1 for the dancer, less for its reflection in the floor

out vec4 frag_color;

void main() {
    vec2 p = gl_FragCoord.xy;
    vec2 ab = v_b_px - v_a_px;
    float h = clamp(dot(p - v_a_px, ab) / max(dot(ab, ab), 1e-6), 0.0, 1.0);
    float dist = length(p - v_a_px - ab * h);

    float coverage = clamp(v_radius_px - dist + 0.5, 0.0, 1.0);
    float across = clamp(dist / v_radius_px, 0.0, 1.0);
    float tube = mix(u_edge_shade, 1.0, sqrt(1.0 - across * across));
    vec3 core = mix(v_color * tube, vec3(1.0), u_flash);

    float halo = 1.0 - clamp((dist - v_radius_px) / max(u_glow_px, 1e-3), 0.0, 1.0);
    vec3 glow = v_color * (u_glow_strength * halo * halo);

    frag_color = vec4(core * coverage + glow * (1.0 - coverage), coverage) * u_opacity;
}
