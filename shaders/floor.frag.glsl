#version 330 core
// Grid lines anti-aliased from screen derivatives (minor cells plus brighter major lines, the
// minor ones fading out where they would shimmer), and a ring expanding from the dancer on a beat.
in vec2 v_floor_xz;
in vec3 v_ground;
in float v_grid_weight;

uniform vec2 u_focus;
uniform vec3 u_grid_color;
uniform vec3 u_accent;
uniform float u_grid_cell;     // metres
uniform float u_grid_major;    // cells per major line
uniform float u_grid_line_px;
uniform float u_pulse;         // 0..1, decays after each beat
uniform float u_ring_radius;   // metres, grows with the time since the beat

out vec4 frag_color;

// Coverage of lines `width_px` wide at cell coordinates `coord`, whose screen derivative is `step`.
float grid_lines(vec2 coord, vec2 step, float width_px) {
    vec2 cell_distance = abs(fract(coord - 0.5) - 0.5) / step;
    return clamp(0.5 * width_px + 0.5 - min(cell_distance.x, cell_distance.y), 0.0, 1.0);
}

void main() {
    vec2 cell = v_floor_xz / u_grid_cell;
    vec2 step = fwidth(cell);
    float sharp = 1.0 - smoothstep(0.15, 0.6, max(step.x, step.y));
    float minor = grid_lines(cell, step, u_grid_line_px) * sharp;
    float major = grid_lines(cell / u_grid_major, step / u_grid_major, u_grid_line_px * 1.8);
    vec3 color = v_ground + u_grid_color * ((0.45 * minor + 0.9 * major) * v_grid_weight);
    if (u_pulse > 0.004) {
        float ring = smoothstep(0.16, 0.0, abs(length(v_floor_xz - u_focus) - u_ring_radius));
        color += u_accent * (ring * u_pulse * 1.2);
    }
    frag_color = vec4(color, 1.0);
}
