//! The world: scenes, objects, an arm, tasks, and how expert and scripted controllers move.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::canvas::{Canvas, Rgb};

/// Colors objects can have, with their names in task texts.
const COLORS: [(&str, Rgb); 6] = [
    ("red", [200, 40, 40]),
    ("green", [40, 170, 60]),
    ("blue", [40, 70, 200]),
    ("yellow", [220, 200, 40]),
    ("purple", [140, 60, 170]),
    ("orange", [230, 130, 30]),
];

/// A table-top scene: background and table colors and the table's extent (world units).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Scene {
    background: Rgb,
    table: Rgb,
    /// Table rectangle: center x, center y, half width, half height.
    table_rect: (f32, f32, f32, f32),
}

/// The four training scenes, then two held-out ones (new backgrounds and layouts).
pub(crate) const SCENES: [Scene; 6] = [
    Scene {
        background: [70, 80, 95],
        table: [150, 115, 80],
        table_rect: (0.5, 0.45, 0.42, 0.25),
    },
    Scene {
        background: [90, 90, 90],
        table: [170, 170, 160],
        table_rect: (0.5, 0.47, 0.40, 0.24),
    },
    Scene {
        background: [60, 90, 70],
        table: [130, 100, 70],
        table_rect: (0.48, 0.46, 0.44, 0.26),
    },
    Scene {
        background: [100, 85, 70],
        table: [190, 180, 150],
        table_rect: (0.52, 0.45, 0.41, 0.25),
    },
    Scene {
        background: [150, 60, 60],
        table: [80, 80, 110],
        table_rect: (0.42, 0.5, 0.34, 0.2),
    },
    Scene {
        background: [30, 30, 40],
        table: [200, 210, 220],
        table_rect: (0.58, 0.42, 0.36, 0.22),
    },
];

/// How the robot looks and where the camera is.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Embodiment {
    color: Rgb,
    link_width: f32,
    base: (f32, f32),
    links: (f32, f32),
    /// Camera: offset (world units) and zoom.
    camera: (f32, f32, f32),
}

/// The training arm, and a held-out one (shape, colour, base and viewpoint all differ).
pub(crate) const ARMS: [Embodiment; 2] = [
    Embodiment {
        color: [230, 230, 230],
        link_width: 0.035,
        base: (0.5, -0.02),
        links: (0.36, 0.36),
        camera: (0.0, 0.0, 1.0),
    },
    Embodiment {
        color: [40, 40, 40],
        link_width: 0.055,
        base: (0.05, 0.1),
        links: (0.45, 0.42),
        camera: (0.06, -0.04, 0.85),
    },
];

/// What the task is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum TaskKind {
    /// Put an object in a container.
    PickPlace,
    /// Push several objects to one side.
    Sweep,
    /// Put one block on another.
    Stack,
    /// Push a drawer closed.
    Drawer,
}

/// Who moves the arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Behaviour {
    /// Straight to the goal, smoothly.
    Expert,
    /// A randomized controller: detours, hesitation, reversals, failures.
    Scripted,
}

#[derive(Debug, Clone, Copy)]
struct Object {
    color: Rgb,
    ball: bool,
    pos: (f32, f32),
}

/// One generated trajectory: its task text and its frames (RGB, `w × h`).
pub(crate) struct Episode {
    pub(crate) task: String,
    pub(crate) frames: Vec<Vec<u8>>,
}

fn lerp(a: (f32, f32), b: (f32, f32), t: f32) -> (f32, f32) {
    (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t)
}

fn smoothstep(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// A point in the table's area.
fn on_table(rng: &mut ChaCha8Rng, s: &Scene) -> (f32, f32) {
    let (cx, cy, hw, hh) = s.table_rect;
    (
        cx + rng.random_range(-0.8..0.8) * hw,
        cy + rng.random_range(-0.7..0.7) * hh,
    )
}

/// A key pose of the gripper: position, closed, and what it carries/pushes.
#[derive(Debug, Clone, Copy)]
struct Key {
    pos: (f32, f32),
    closed: bool,
}

/// Generates one episode.
#[allow(clippy::too_many_arguments)]
pub(crate) fn episode(
    rng: &mut ChaCha8Rng,
    scene: &Scene,
    arm: &Embodiment,
    kind: TaskKind,
    behaviour: Behaviour,
    frames: usize,
    (w, h): (usize, usize),
    noise: i16,
) -> Episode {
    let mut palette: Vec<usize> = (0..COLORS.len()).collect();
    for i in (1..palette.len()).rev() {
        palette.swap(i, rng.random_range(0..=i));
    }
    let home = (arm.base.0 + 0.05, arm.base.1 + 0.3);
    let n_objects = if kind == TaskKind::Sweep {
        3
    } else {
        2 + rng.random_range(0..2)
    };
    let mut objects: Vec<Object> = (0..n_objects)
        .map(|i| Object {
            color: COLORS[palette[i]].1,
            ball: rng.random_bool(0.5),
            pos: on_table(rng, scene),
        })
        .collect();
    let target = on_table(rng, scene);
    let bowl = rng.random_bool(0.5);
    let mut drawer_open = 0.0f32;
    let drawer_pos = (scene.table_rect.0 + 0.25, scene.table_rect.1 - 0.12);
    let shape_name = |o: &Object| if o.ball { "ball" } else { "block" };
    let (task, keys): (String, Vec<Key>) = match kind {
        TaskKind::PickPlace => {
            let o = objects[0];
            let container = if bowl { "bowl" } else { "plate" };
            let task = format!(
                "put the {} {} in the {container}",
                COLORS[palette[0]].0,
                shape_name(&o)
            );
            let keys = vec![
                Key {
                    pos: home,
                    closed: false,
                },
                Key {
                    pos: o.pos,
                    closed: false,
                },
                Key {
                    pos: o.pos,
                    closed: true,
                },
                Key {
                    pos: target,
                    closed: true,
                },
                Key {
                    pos: target,
                    closed: false,
                },
            ];
            (task, keys)
        }
        TaskKind::Stack => {
            objects[0].ball = false;
            objects[1].ball = false;
            let task = format!(
                "stack the {} block on the {} block",
                COLORS[palette[0]].0, COLORS[palette[1]].0
            );
            let top = (objects[1].pos.0, objects[1].pos.1 - 0.03);
            let keys = vec![
                Key {
                    pos: home,
                    closed: false,
                },
                Key {
                    pos: objects[0].pos,
                    closed: false,
                },
                Key {
                    pos: objects[0].pos,
                    closed: true,
                },
                Key {
                    pos: top,
                    closed: true,
                },
                Key {
                    pos: top,
                    closed: false,
                },
            ];
            (task, keys)
        }
        TaskKind::Sweep => {
            let (cx, cy, hw, _) = scene.table_rect;
            for o in objects.iter_mut() {
                o.pos.1 = cy + rng.random_range(-0.05..0.05);
            }
            let task = "sweep the objects to the left side of the table".to_string();
            let keys = vec![
                Key {
                    pos: home,
                    closed: true,
                },
                Key {
                    pos: (cx + hw * 0.9, cy),
                    closed: true,
                },
                Key {
                    pos: (cx - hw * 0.7, cy),
                    closed: true,
                },
            ];
            (task, keys)
        }
        TaskKind::Drawer => {
            drawer_open = 0.12;
            let handle = (drawer_pos.0, drawer_pos.1 + 0.06 + drawer_open);
            let task = "slide the drawer closed".to_string();
            let keys = vec![
                Key {
                    pos: home,
                    closed: true,
                },
                Key {
                    pos: handle,
                    closed: true,
                },
                Key {
                    pos: (handle.0, handle.1 - drawer_open),
                    closed: true,
                },
            ];
            (task, keys)
        }
    };
    let keys = match behaviour {
        Behaviour::Expert => keys,
        Behaviour::Scripted => scramble(rng, scene, keys),
    };
    // The gripper's pose at each frame: arc-length-free interpolation over the key segments.
    let segments = keys.len() - 1;
    let mut carried: Option<usize> = None;
    let mut out = Vec::with_capacity(frames);
    for t in 0..frames {
        let u = t as f32 / (frames - 1).max(1) as f32 * segments as f32;
        let seg = (u.floor() as usize).min(segments - 1);
        let frac = smoothstep(u - seg as f32);
        let (a, b) = (keys[seg], keys[seg + 1]);
        let ee = lerp(a.pos, b.pos, frac);
        let closed = if frac < 0.5 { a.closed } else { b.closed };
        match kind {
            TaskKind::PickPlace | TaskKind::Stack => {
                if closed && carried.is_none() {
                    carried = objects
                        .iter()
                        .position(|o| (o.pos.0 - ee.0).hypot(o.pos.1 - ee.1) < 0.04);
                }
                if !closed {
                    carried = None;
                }
                if let Some(i) = carried {
                    objects[i].pos = ee;
                }
            }
            TaskKind::Sweep => {
                for o in objects.iter_mut() {
                    if (o.pos.1 - ee.1).abs() < 0.06
                        && o.pos.0 < ee.0 + 0.03
                        && o.pos.0 > ee.0 - 0.06
                        && b.pos.0 < a.pos.0
                    {
                        o.pos.0 = ee.0 - 0.06;
                    }
                }
            }
            TaskKind::Drawer => {
                let handle_y = drawer_pos.1 + 0.06 + drawer_open;
                if ee.1 < handle_y && (ee.0 - drawer_pos.0).abs() < 0.06 {
                    drawer_open = (ee.1 - drawer_pos.1 - 0.06).clamp(0.0, 0.12);
                }
            }
        }
        out.push(render(
            rng,
            scene,
            arm,
            &objects,
            target,
            bowl,
            kind,
            drawer_pos,
            drawer_open,
            ee,
            closed,
            (w, h),
            noise,
        ));
    }
    Episode { task, frames: out }
}

/// A randomized controller's version of the key poses: detours, hesitation (repeated keys),
/// reversals (going back), and failures (releasing or stopping short).
fn scramble(rng: &mut ChaCha8Rng, scene: &Scene, keys: Vec<Key>) -> Vec<Key> {
    let mut out = vec![keys[0]];
    for k in &keys[1..] {
        let last = *out.last().expect("non-empty");
        match rng.random_range(0..4) {
            0 => out.push(Key {
                pos: on_table(rng, scene),
                closed: last.closed,
            }), // detour
            1 => out.push(last), // hesitate
            2 => out.push(Key {
                pos: lerp(last.pos, out[0].pos, 0.6),
                closed: last.closed,
            }), // reverse
            _ => {}
        }
        out.push(*k);
    }
    if rng.random_bool(0.5) {
        // Failure: let go somewhere else, or wander off at the end.
        let i = rng.random_range(1..out.len());
        out.truncate(i + 1);
        out.push(Key {
            pos: on_table(rng, scene),
            closed: false,
        });
    }
    out
}

#[allow(clippy::too_many_arguments)]
fn render(
    rng: &mut ChaCha8Rng,
    scene: &Scene,
    arm: &Embodiment,
    objects: &[Object],
    target: (f32, f32),
    bowl: bool,
    kind: TaskKind,
    drawer_pos: (f32, f32),
    drawer_open: f32,
    ee: (f32, f32),
    closed: bool,
    (w, h): (usize, usize),
    noise: i16,
) -> Vec<u8> {
    let (ox, oy, zoom) = arm.camera;
    let s = w as f32 * zoom;
    let px = |p: (f32, f32)| {
        (
            ((p.0 - 0.5) * s) + w as f32 / 2.0 + ox * w as f32,
            ((p.1 - 0.375) * s) + h as f32 / 2.0 + oy * w as f32,
        )
    };
    let len = |l: f32| l * s;
    let mut c = Canvas::new(w, h, scene.background);
    let (tx, ty, thw, thh) = scene.table_rect;
    let (cx, cy) = px((tx, ty));
    c.rect(cx, cy, len(thw), len(thh), scene.table);
    if kind == TaskKind::Drawer {
        let (dx, dy) = px((drawer_pos.0, drawer_pos.1 + drawer_open / 2.0));
        c.rect(
            dx,
            dy,
            len(0.08),
            len(0.05 + drawer_open / 2.0),
            [110, 80, 50],
        );
        let (hx, hy) = px((drawer_pos.0, drawer_pos.1 + 0.06 + drawer_open));
        c.rect(hx, hy, len(0.03), len(0.008), [40, 40, 40]);
    }
    if matches!(kind, TaskKind::PickPlace) {
        let (bx, by) = px(target);
        if bowl {
            c.ring(bx, by, len(0.06), len(0.015), [240, 240, 240]);
        } else {
            c.disc(bx, by, len(0.06), [225, 225, 215]);
        }
    }
    for o in objects {
        let (x, y) = px(o.pos);
        if o.ball {
            c.disc(x, y, len(0.025), o.color);
        } else {
            c.rect(x, y, len(0.023), len(0.023), o.color);
        }
    }
    // Two-link arm from the base to the gripper (elbow-up inverse kinematics).
    let (l1, l2) = arm.links;
    let (dx, dy) = (ee.0 - arm.base.0, ee.1 - arm.base.1);
    let dist = dx.hypot(dy).clamp(1e-3, l1 + l2 - 1e-3);
    let cos_elbow = ((dist * dist - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)).clamp(-1.0, 1.0);
    let elbow_angle = cos_elbow.acos();
    let shoulder = dy.atan2(dx) - (l2 * elbow_angle.sin()).atan2(l1 + l2 * elbow_angle.cos());
    let elbow = (
        arm.base.0 + l1 * shoulder.cos(),
        arm.base.1 + l1 * shoulder.sin(),
    );
    c.segment(px(arm.base), px(elbow), len(arm.link_width), arm.color);
    c.segment(px(elbow), px(ee), len(arm.link_width * 0.8), arm.color);
    let spread = if closed { 0.012 } else { 0.03 };
    let fingers = [(-spread, 0.0), (spread, 0.0)];
    for (fx, _) in fingers {
        c.segment(
            px((ee.0 + fx, ee.1 - 0.01)),
            px((ee.0 + fx, ee.1 + 0.03)),
            len(0.01),
            [60, 60, 60],
        );
    }
    c.noise(rng, noise);
    c.data
}
