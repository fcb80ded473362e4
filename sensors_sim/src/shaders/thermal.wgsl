// Thermal (LWIR) and RGB rendering of the sartwin world. World coordinates are NED metres
// relative to `frame.origin` (the camera's position, so that f32 keeps centimetres far from
// the scenario origin).
//
// Thermal: the rasteriser draws the solids (the world's surfaces and the actors) and their
// instance ids; the sea and the sky are analytic (a plane and a dome) and the CPU shades them
// wherever nothing solid was drawn (sartwin's `thermal::Background`): on llvmpipe a full
// screen of fragments costs ~0.75 ms a frame before any shading, the CPU's pass over the
// readback ~0.2 ms. Per solid pixel the at-sensor radiance
//   L = tau * eps * W(T_obj) + tau * (1 - eps) * W(T_refl) + (1 - tau) * W(T_atm),
// tau = exp(-k d); the reflected surroundings are the air, so the CPU hands over
// `eps W(T_obj) + (1 - eps) W(T_atm)` per surface. Solids below the water level are cut
// away (water is opaque in the LWIR: the sea shows there). Counts: offset + gain * L, written
// with two fractional bits (counts * 4, u16) so that the CPU can apply vignetting, temporal
// noise and the column and row fixed-pattern offsets and round to 14 bits without a second
// rounding step. The high half of the same u32 target carries the instance id of what each
// pixel sees (0 = no instance); the target is cleared to 0xffffffff, "nothing drawn".
//
// RGB (mapping camera): everything is rasterised, the water plane and a full-screen sky
// triangle at the far plane included (less-or-equal depth: drawn only where nothing nearer
// was).

struct Frame {
    clip_from_world: mat4x4<f32>,
    ned_from_camera: mat4x4<f32>,
    // xyz: camera position relative to the render origin (always 0 here), w: time, s.
    camera: vec4<f32>,
    // x: extinction 1/m, y: W(T_atm), z: W(sky zenith), w: W(sky at the horizon).
    atmosphere: vec4<f32>,
    // x: offset counts, y: gain counts per radiance, z: temporal noise sigma, counts,
    // w: vignetting (fractional signal loss at the image corner); z and w are applied by the
    // CPU, not here.
    response: vec4<f32>,
    // x: fx, y: fy, z: cx, w: cy (pixels).
    intrinsics: vec4<f32>,
    // x: wave slope sigma (sea state), y: sun elevation sin, z: water origin north, w: east.
    sea: vec4<f32>,
    // x: water level (NED z, m; solids below it are cut away; a huge value without water).
    water: vec4<f32>,
    // x: frame seed, y: width, z: height, w: unused.
    ids: vec4<u32>,
};

struct Surface {
    // Thermal: x: radiance leaving the surface (solids: eps W(T_obj) + (1 - eps) W(T_atm); water:
    // W(T_obj)), y: normal emissivity, z: kind (0 solid, 1 water, 2 sky), w: instance id.
    thermal: vec4<f32>,
    // rgb albedo for the mapping camera, a: texture contrast (negative: the sky).
    albedo: vec4<f32>,
};

@group(0) @binding(0) var<uniform> frame: Frame;
@group(0) @binding(1) var<uniform> surfaces: array<Surface, 256>;
@group(0) @binding(2) var<uniform> actors: array<mat4x4<f32>, 64>;

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) surface: u32,
    @location(3) actor: u32,
};

// What every pipeline needs from a vertex: clip position, world position, normal.
struct Placed {
    clip: vec4<f32>,
    world: vec3<f32>,
    normal: vec3<f32>,
};

// The sky is one full-screen triangle at the far plane (xy in normalised device
// coordinates), drawn where nothing else is; it carries the view ray of each pixel.
const SKY_ACTOR: u32 = 65535u;

fn place(v: VertexIn) -> Placed {
    var out: Placed;
    var p = vec4<f32>(v.position, 1.0);
    var n = vec4<f32>(v.normal, 0.0);
    if (v.actor == SKY_ACTOR) {
        let w = f32(frame.ids.y);
        let h = f32(frame.ids.z);
        let px = vec2<f32>((v.position.x + 1.0) * 0.5 * w - 0.5, (1.0 - v.position.y) * 0.5 * h - 0.5);
        let ray = vec3<f32>((px - frame.intrinsics.zw) / frame.intrinsics.xy, 1.0);
        let dir = (frame.ned_from_camera * vec4<f32>(ray, 0.0)).xyz;
        out.clip = vec4<f32>(v.position.xy, 1.0, 1.0);
        out.world = frame.camera.xyz + dir * 1000.0;
    } else {
        if (v.actor > 0u) {
            let m = actors[min(v.actor, 63u)];
            p = m * p;
            n = m * n;
        }
        out.clip = frame.clip_from_world * p;
        out.world = p.xyz;
    }
    out.normal = n.xyz;
    return out;
}

// Few varyings: llvmpipe pays for each one on every pixel.
struct ThermalVarying {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    // The surface's uniforms, looked up once per vertex rather than once per pixel.
    @location(1) @interpolate(flat) thermal: vec4<f32>,
};

@vertex
fn vs_thermal(v: VertexIn) -> ThermalVarying {
    let p = place(v);
    var out: ThermalVarying;
    out.clip = p.clip;
    out.world = p.world;
    out.thermal = surfaces[min(v.surface, 255u)].thermal;
    return out;
}

struct RgbVarying {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) @interpolate(flat) albedo: vec4<f32>,
};

@vertex
fn vs_rgb(v: VertexIn) -> RgbVarying {
    let p = place(v);
    var out: RgbVarying;
    out.clip = p.clip;
    out.world = p.world;
    out.normal = p.normal;
    out.albedo = surfaces[min(v.surface, 255u)].albedo;
    return out;
}

fn pcg(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

fn unit(h: u32) -> f32 {
    return (f32(h >> 8u) + 0.5) / 16777216.0;
}

// Low 16 bits: counts * 4; high 16 bits: instance id.
struct ThermalOut {
    @location(0) packed: u32,
};

// Solid surfaces: the leaving radiance through the path.
fn solid(in: ThermalVarying) -> ThermalOut {
    let d = length(frame.camera.xyz - in.world);
    let tau = exp(-frame.atmosphere.x * d);
    return to_counts(in, tau * in.thermal.x + (1.0 - tau) * frame.atmosphere.y);
}

@fragment
fn fs_thermal_solid(in: ThermalVarying) -> ThermalOut {
    return solid(in);
}

// Solids that reach below the water level (actors, partly submerged surfaces): the part
// under water is cut away. A separate entry point because a `discard` makes llvmpipe test
// depth after shading, which the world's dry surfaces need not pay for.
@fragment
fn fs_thermal_clipped(in: ThermalVarying) -> ThermalOut {
    if (in.world.z > frame.water.x) {
        discard;
    }
    return solid(in);
}

// Radiance to counts through the response, packed with the instance id. Vignetting and the
// temporal noise are the CPU's (sartwin's `thermal::PixelModel`): on llvmpipe the fragment
// position alone costs a shader ~0.5 ms a frame, and the CPU's pass over the readback
// applies them in the same vectorised loop that adds the fixed pattern.
fn to_counts(in: ThermalVarying, radiance: f32) -> ThermalOut {
    let counts = frame.response.x + frame.response.y * radiance;
    var out: ThermalOut;
    out.packed = u32(clamp(counts * 4.0 + 0.5, 0.0, 65532.0)) | (u32(in.thermal.w) << 16u);
    return out;
}

// Nadir RGB mapping camera: per-material albedo with a procedural texture (value noise on
// the world position, so features stay put as the camera moves) under a sun term.
fn value_noise(p: vec2<f32>) -> f32 {
    let i = vec2<i32>(floor(p));
    let f = fract(p);
    let w = f * f * (3.0 - 2.0 * f);
    let h00 = unit(pcg(u32(i.x) + pcg(u32(i.y))));
    let h10 = unit(pcg(u32(i.x + 1) + pcg(u32(i.y))));
    let h01 = unit(pcg(u32(i.x) + pcg(u32(i.y + 1))));
    let h11 = unit(pcg(u32(i.x + 1) + pcg(u32(i.y + 1))));
    return mix(mix(h00, h10, w.x), mix(h01, h11, w.x), w.y);
}

@fragment
fn fs_rgb(in: RgbVarying) -> @location(0) vec4<f32> {
    let s = in;
    // The sky's albedo carries a negative texture contrast.
    if (s.albedo.a < 0.0) {
        return vec4<f32>(0.55, 0.7, 0.9, 1.0);
    }
    let p = in.world.xy + frame.sea.zw;
    let texture = 0.5 * value_noise(p * 1.7) + 0.3 * value_noise(p * 6.1) + 0.2 * value_noise(p * 23.0);
    let shade = 0.55 + 0.45 * clamp(-normalize(in.normal).z, 0.0, 1.0) * (0.4 + 0.6 * frame.sea.y);
    let c = s.albedo.rgb * (1.0 + s.albedo.a * (texture - 0.5) * 2.0) * shade;
    return vec4<f32>(clamp(c, vec3<f32>(0.0), vec3<f32>(1.0)), 1.0);
}
