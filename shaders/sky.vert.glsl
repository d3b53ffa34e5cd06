#version 330 core
// A screen-wide band from just below the floor's far edge to the top of the screen: the floor
// mesh covers everything beneath it, so those pixels are never shaded twice.
uniform float u_bottom_y;      // NDC height where the band starts

noperspective out float v_ndc_y;

void main() {
    vec2 corner = vec2(gl_VertexID % 2 == 0 ? -1.0 : 1.0, gl_VertexID < 2 ? min(u_bottom_y, 1.0) : 1.0);
    v_ndc_y = corner.y;
    gl_Position = vec4(corner, 0.0, 1.0);
}
