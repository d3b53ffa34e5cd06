#version 330 core
// The floor: a polar mesh centred on the dancer, dense near them and sparse towards the horizon.
// The smooth lighting terms (spotlight pool, contact shadow, grid brightness, haze) are evaluated
// per vertex and interpolated, so the per-pixel work is only the grid lines and the beat ring.
in vec2 in_offset;             // metres from the dancer, on the floor

uniform mat4 u_view_proj;
uniform vec3 u_eye;
uniform vec2 u_focus;          // dancer position on the floor (x, z)
uniform vec3 u_floor_color;
uniform vec3 u_spot_color;
uniform float u_grid_radius;   // metres around the dancer where the grid is bright
uniform float u_fog_distance;  // metres at which the floor is half hidden in the haze

uniform vec3 u_horizon;

out vec2 v_floor_xz;
out vec3 v_ground;             // lit floor, already blended into the haze
out float v_grid_weight;       // grid brightness near the dancer, times the haze transmission

// 1 at distance 0, 0 from sqrt(radius_sq) on, smooth, from the squared distance.
float falloff(float distance_sq, float radius_sq) {
    float x = clamp(1.0 - distance_sq / radius_sq, 0.0, 1.0);
    return x * x;
}

void main() {
    vec2 floor_xz = u_focus + in_offset;
    float dancer_sq = dot(in_offset, in_offset);
    v_floor_xz = floor_xz;
    vec3 lit = (u_floor_color + u_spot_color * falloff(dancer_sq, 7.0)) * (1.0 - 0.6 * falloff(dancer_sq, 0.3));
    vec2 from_eye = floor_xz - u_eye.xz;
    float range_sq = dot(from_eye, from_eye) + u_eye.y * u_eye.y;
    float fog = range_sq / (range_sq + u_fog_distance * u_fog_distance);
    v_ground = mix(lit, u_horizon, fog);
    v_grid_weight = (0.2 + 0.8 * falloff(dancer_sq, 3.0 * u_grid_radius * u_grid_radius)) * (1.0 - fog);
    gl_Position = u_view_proj * vec4(floor_xz.x, 0.0, floor_xz.y, 1.0);
}
