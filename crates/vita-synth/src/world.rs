//! The world: scenes, objects, an arm, a [`State`] that is rendered and described in words,
//! and how the expert and scripted controllers move.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::canvas::{Canvas, Rgb};

/// Colors objects can have, with their names in task texts and captions.
pub(crate) const COLORS: [(&str, Rgb); 6] = [
    ("red", [200, 40, 40]),
    ("green", [40, 170, 60]),
    ("blue", [40, 70, 200]),
    ("yellow", [220, 200, 40]),
    ("purple", [140, 60, 170]),
    ("orange", [230, 130, 30]),
];

/// A table-top scene: its table's name, background and table colors and the table's extent
/// (world units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Scene {
    name: &'static str,
    background: Rgb,
    table: Rgb,
    /// Table rectangle: center x, center y, half width, half height.
    table_rect: (f32, f32, f32, f32),
}

/// World version 2's four training scenes, then two held-out ones (new backgrounds and
/// layouts).
const V2_SCENES: [Scene; 6] = [
    Scene {
        name: "brown",
        background: [70, 80, 95],
        table: [150, 115, 80],
        table_rect: (0.5, 0.45, 0.42, 0.25),
    },
    Scene {
        name: "grey",
        background: [90, 90, 90],
        table: [170, 170, 160],
        table_rect: (0.5, 0.47, 0.40, 0.24),
    },
    Scene {
        name: "dark brown",
        background: [60, 90, 70],
        table: [130, 100, 70],
        table_rect: (0.48, 0.46, 0.44, 0.26),
    },
    Scene {
        name: "beige",
        background: [100, 85, 70],
        table: [190, 180, 150],
        table_rect: (0.52, 0.45, 0.41, 0.25),
    },
    Scene {
        name: "blue",
        background: [150, 60, 60],
        table: [80, 80, 110],
        table_rect: (0.42, 0.5, 0.34, 0.2),
    },
    Scene {
        name: "white",
        background: [30, 30, 40],
        table: [200, 210, 220],
        table_rect: (0.58, 0.42, 0.36, 0.22),
    },
];

/// Version 3's scenes: the same colours and names, tables that fill a square frame.
const V3_SCENES: [Scene; 6] = [
    Scene {
        table_rect: (0.5, 0.43, 0.44, 0.37),
        ..V2_SCENES[0]
    },
    Scene {
        table_rect: (0.5, 0.44, 0.42, 0.36),
        ..V2_SCENES[1]
    },
    Scene {
        table_rect: (0.49, 0.43, 0.45, 0.38),
        ..V2_SCENES[2]
    },
    Scene {
        table_rect: (0.51, 0.42, 0.43, 0.37),
        ..V2_SCENES[3]
    },
    Scene {
        table_rect: (0.46, 0.46, 0.39, 0.33),
        ..V2_SCENES[4]
    },
    Scene {
        table_rect: (0.54, 0.41, 0.40, 0.34),
        ..V2_SCENES[5]
    },
];

/// How the robot looks and where the camera is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Embodiment {
    pub(crate) name: &'static str,
    color: Rgb,
    link_width: f32,
    base: (f32, f32),
    links: (f32, f32),
    /// Camera: offset (frame widths) and zoom.
    camera: (f32, f32, f32),
}

/// Version 2's training arm, and a held-out one (shape, colour, base and viewpoint all
/// differ).
const V2_ARMS: [Embodiment; 2] = [
    Embodiment {
        name: "white",
        color: [230, 230, 230],
        link_width: 0.035,
        base: (0.5, -0.02),
        links: (0.36, 0.36),
        camera: (0.0, 0.0, 1.0),
    },
    Embodiment {
        name: "black",
        color: [40, 40, 40],
        link_width: 0.055,
        base: (0.05, 0.1),
        links: (0.45, 0.42),
        camera: (0.06, -0.04, 0.85),
    },
];

/// Version 3's arms: longer links to reach the bigger tables, thicker ones to be seen.
const V3_ARMS: [Embodiment; 2] = [
    Embodiment {
        link_width: 0.05,
        base: (0.5, -0.05),
        links: (0.45, 0.45),
        ..V2_ARMS[0]
    },
    Embodiment {
        link_width: 0.075,
        base: (0.0, 0.12),
        links: (0.55, 0.5),
        camera: (-0.02, 0.02, 0.88),
        ..V2_ARMS[1]
    },
];

/// Everything that makes one version of the world look and behave as it does: scenes, arms,
/// the camera, the sizes things are drawn at, and the distances the rules and the
/// controllers use (world units; a frame spans `view.1` of them at zoom 1).
#[derive(Debug, PartialEq)]
pub(crate) struct Geometry {
    pub(crate) version: u32,
    pub(crate) scenes: [Scene; 6],
    pub(crate) arms: [Embodiment; 2],
    /// Frame height over width, as a fraction (numerator, denominator).
    pub(crate) aspect: (usize, usize),
    /// The world point at the frame's centre for a camera without offset, and the world
    /// width the frame spans at zoom 1.
    view: ((f32, f32), f32),
    /// Ball radius, block half side.
    pub(crate) ball_r: f32,
    pub(crate) block_half: f32,
    /// Container outer radius; a bowl's rim width.
    pub(crate) container_r: f32,
    rim: f32,
    /// An object closer than this to a container's centre is in (on) it.
    pub(crate) in_container: f32,
    /// The gripper grasps an object (or the drawer's handle) closer than this when it closes.
    grasp: f32,
    /// A block on another sits this much behind it (drawn higher in the frame), within
    /// `stack_tol`.
    pub(crate) stack_offset: f32,
    stack_tol: f32,
    /// How far a drawer opens; its cabinet's half width and depth (the handle is at the
    /// front, `drawer_half.1` ahead of its position plus how far it is open); where it stands
    /// from the table's centre.
    pub(crate) drawer_travel: f32,
    pub(crate) drawer_half: (f32, f32),
    drawer_offset: (f32, f32),
    /// "next to": the gripper this close to an object.
    near: f32,
    /// A closed gripper sweeping left pushes objects within `sweep_band` of its height,
    /// from `sweep_behind` right of where it was, to `sweep_ahead` left of it.
    sweep_band: f32,
    sweep_behind: f32,
    sweep_ahead: f32,
    /// The sweep's start and end, as fractions of the table's half width from its centre.
    sweep_keys: (f32, f32),
    /// Placement: the least distance between the centres of two objects, of an object and
    /// a container, of an object's new spot and anything (taking out, moving aside), of the
    /// scripted controller's detour from the object and the goal, and between anything in a
    /// corpus state; tries per spot.
    gap_objects: f32,
    gap_container: f32,
    gap_release: f32,
    gap_away: f32,
    gap_random: f32,
    tries: usize,
    /// Jitter of an object put in a container at the start (take out), in a corpus
    /// container, and of a corpus gripper near an object; and of the sweep's objects.
    jitter_takeout: f32,
    jitter_in: f32,
    jitter_near: f32,
    jitter_sweep: f32,
    /// A missed grasp closes this far (range) from the object.
    miss: (f32, f32),
    /// How high a held object is drawn above where it is (0: not lifted, no shadow).
    pub(crate) lift: f32,
    /// Fingers: half spread open, closed on nothing, closed on an object; width; extent
    /// above and below the gripper's point.
    fingers: (f32, f32, f32),
    finger_width: f32,
    finger_extent: (f32, f32),
}

/// World version 2: the world as it was through vita 0.2 (objects a few pixels across in a
/// wide frame).
pub(crate) const V2: Geometry = Geometry {
    version: 2,
    scenes: V2_SCENES,
    arms: V2_ARMS,
    aspect: (3, 4),
    view: ((0.5, 0.375), 1.0),
    ball_r: 0.025,
    block_half: 0.023,
    container_r: 0.06,
    rim: 0.015,
    in_container: 0.045,
    grasp: 0.04,
    stack_offset: 0.03,
    stack_tol: 0.02,
    drawer_travel: 0.12,
    drawer_half: (0.08, 0.06),
    drawer_offset: (0.25, -0.12),
    near: 0.07,
    sweep_band: 0.06,
    sweep_behind: 0.03,
    sweep_ahead: 0.06,
    sweep_keys: (0.9, -0.7),
    gap_objects: 0.09,
    gap_container: 0.12,
    gap_release: 0.15,
    gap_away: 0.25,
    gap_random: 0.08,
    tries: 32,
    jitter_takeout: 0.015,
    jitter_in: 0.02,
    jitter_near: 0.05,
    jitter_sweep: 0.05,
    miss: (0.055, 0.08),
    lift: 0.0,
    fingers: (0.03, 0.012, 0.012),
    finger_width: 0.01,
    finger_extent: (0.01, 0.03),
};

/// World version 3: a square frame that the table fills; objects, containers and the drawer
/// a seventh to a third of the frame across; an object in (on) a container well inside its
/// rim and one beside it a clear gap away; a held object lifted over its shadow between
/// closed fingers; a stacked block overlapping half of the one below; an open drawer's
/// inside dark.
pub(crate) const V3: Geometry = Geometry {
    version: 3,
    scenes: V3_SCENES,
    arms: V3_ARMS,
    aspect: (1, 1),
    view: ((0.5, 0.42), 0.9),
    ball_r: 0.065,
    block_half: 0.06,
    container_r: 0.15,
    rim: 0.03,
    in_container: 0.04,
    grasp: 0.05,
    stack_offset: 0.06,
    stack_tol: 0.03,
    drawer_travel: 0.15,
    drawer_half: (0.13, 0.065),
    drawer_offset: (0.24, -0.24),
    near: 0.15,
    sweep_band: 0.11,
    sweep_behind: 0.05,
    sweep_ahead: 0.11,
    sweep_keys: (0.85, -0.55),
    gap_objects: 0.19,
    gap_container: 0.28,
    gap_release: 0.28,
    gap_away: 0.3,
    gap_random: 0.19,
    tries: 200,
    jitter_takeout: 0.015,
    jitter_in: 0.015,
    jitter_near: 0.1,
    jitter_sweep: 0.05,
    miss: (0.12, 0.16),
    lift: 0.05,
    fingers: (0.1, 0.025, 0.075),
    finger_width: 0.025,
    finger_extent: (0.04, 0.06),
};

/// The geometry of world `version` (2 or 3).
pub(crate) fn geometry(version: u32) -> Option<&'static Geometry> {
    match version {
        2 => Some(&V2),
        3 => Some(&V3),
        _ => None,
    }
}

/// What the task is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum TaskKind {
    /// Put an object in (on) a container.
    PickPlace,
    /// Take an object out of (off) a container.
    TakeOut,
    /// Push several objects to one side.
    Sweep,
    /// Put one block on another.
    Stack,
    /// Close an open drawer.
    DrawerClose,
    /// Open a closed drawer.
    DrawerOpen,
    /// Open the drawer and close it again (first and last frames alike).
    DrawerOpenClose,
    /// Pick a block up, move it aside and put it back (first and last frames alike).
    LiftBack,
    /// Put an object in the container and take it out again to where it was.
    InOut,
}

/// Who moves the arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Behaviour {
    /// Straight to the goal, smoothly.
    Expert,
    /// A non-expert controller: missed grasps and retries, drops, long pauses, the wrong
    /// object, moving away from the goal and back, stopping short.
    Scripted,
}

/// An object on the table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Object {
    /// Index into [`COLORS`].
    pub(crate) color: usize,
    pub(crate) ball: bool,
    pub(crate) pos: (f32, f32),
}

/// A bowl or a plate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Container {
    pub(crate) bowl: bool,
    pub(crate) pos: (f32, f32),
}

/// A drawer: its body's position and how far it is pulled out (0 closed .. the geometry's
/// `drawer_travel`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Drawer {
    pub(crate) pos: (f32, f32),
    pub(crate) open: f32,
    /// The handle's distance ahead of `pos` when closed.
    pub(crate) front: f32,
    /// The gripper holds its handle.
    pub(crate) held: bool,
}

impl Drawer {
    pub(crate) fn handle(&self) -> (f32, f32) {
        (self.pos.0, self.pos.1 + self.front + self.open)
    }
}

/// Everything a frame shows: the scene, the arm, the objects, the container and drawer (when
/// present) and the gripper. [`render`] draws it; [`captions`] and [`tasks`] say it in words.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct State {
    /// The world's version.
    pub(crate) geo: &'static Geometry,
    /// Index into the geometry's `scenes`.
    pub(crate) scene: usize,
    /// Index into the geometry's `arms`.
    pub(crate) arm: usize,
    pub(crate) objects: Vec<Object>,
    pub(crate) container: Option<Container>,
    pub(crate) drawer: Option<Drawer>,
    /// The gripper's position.
    pub(crate) ee: (f32, f32),
    pub(crate) closed: bool,
    /// The object in the gripper.
    pub(crate) holding: Option<usize>,
}

fn dist(a: (f32, f32), b: (f32, f32)) -> f32 {
    (a.0 - b.0).hypot(a.1 - b.1)
}

impl State {
    /// Moves the gripper to `ee`, open or closed, and lets the world follow: closing grasps
    /// the nearest object (or the drawer's handle) within reach, opening lets go (an object
    /// stays where it was let go), a held object or handle moves with the gripper, and a
    /// closed gripper moving left pushes the objects in its way (`sweeping`).
    fn step(&mut self, ee: (f32, f32), closed: bool, sweeping: bool) {
        let closing = closed && !self.closed;
        let from = self.ee;
        self.ee = ee;
        self.closed = closed;
        if !closed {
            self.holding = None;
            if let Some(d) = &mut self.drawer {
                d.held = false;
            }
        }
        if closing {
            let near = self
                .objects
                .iter()
                .enumerate()
                .map(|(i, o)| (i, dist(o.pos, ee)))
                .filter(|&(_, d)| d < self.geo.grasp)
                .min_by(|a, b| a.1.total_cmp(&b.1));
            self.holding = near.map(|(i, _)| i);
            if let Some(d) = &mut self.drawer {
                d.held = self.holding.is_none() && dist(d.handle(), ee) < self.geo.grasp;
            }
        }
        if let Some(i) = self.holding {
            self.objects[i].pos = ee;
        }
        if let Some(d) = &mut self.drawer {
            if d.held {
                d.open = (ee.1 - d.pos.1 - d.front).clamp(0.0, self.geo.drawer_travel);
            }
        }
        if sweeping && closed {
            // Everything the gripper passed over since the last frame is pushed ahead of it.
            let g = self.geo;
            for o in self.objects.iter_mut() {
                if (o.pos.1 - ee.1).abs() < g.sweep_band
                    && o.pos.0 < from.0 + g.sweep_behind
                    && o.pos.0 > ee.0 - g.sweep_ahead
                {
                    o.pos.0 = ee.0 - g.sweep_ahead;
                }
            }
        }
    }

    fn table(&self) -> &Scene {
        &self.geo.scenes[self.scene]
    }

    /// Whether object `i` is in the container (and not in the gripper).
    pub(crate) fn in_container(&self, i: usize) -> bool {
        self.holding != Some(i)
            && self
                .container
                .is_some_and(|c| dist(c.pos, self.objects[i].pos) < self.geo.in_container)
    }

    /// Whether object `i` is a block sitting on block `j` (and not in the gripper).
    pub(crate) fn on_block(&self, i: usize, j: usize) -> bool {
        let (a, b) = (self.objects[i], self.objects[j]);
        i != j
            && !a.ball
            && !b.ball
            && self.holding != Some(i)
            && dist(a.pos, (b.pos.0, b.pos.1 - self.geo.stack_offset)) < self.geo.stack_tol
    }

    /// Whether every object lies on the left part of the table (the sweep's goal).
    fn swept_left(&self) -> bool {
        let (cx, _, hw, _) = self.table().table_rect;
        !self.objects.is_empty() && self.objects.iter().all(|o| o.pos.0 < cx - 0.4 * hw)
    }

    /// The drawer's state in words.
    fn drawer_words(&self) -> Option<&'static str> {
        let travel = self.geo.drawer_travel;
        self.drawer.map(|d| {
            if d.open < 0.25 * travel {
                "closed"
            } else if d.open < 0.75 * travel {
                "half open"
            } else {
                "open"
            }
        })
    }
}

/// "red ball", "blue block".
pub(crate) fn object_name(o: &Object) -> String {
    let shape = if o.ball { "ball" } else { "block" };
    format!("{} {shape}", COLORS[o.color].0)
}

fn container_name(c: &Container) -> &'static str {
    if c.bowl {
        "bowl"
    } else {
        "plate"
    }
}

/// "in the bowl" / "on the plate".
fn in_container_words(c: &Container) -> String {
    if c.bowl {
        "in the bowl".into()
    } else {
        "on the plate".into()
    }
}

/// Short captions of a state, each one fact, then (last) the full description of all of them.
pub(crate) fn captions(s: &State) -> Vec<String> {
    let mut facts = Vec::new();
    for (i, o) in s.objects.iter().enumerate() {
        let name = object_name(o);
        let fact = if s.holding == Some(i) {
            format!("the gripper is holding the {name}")
        } else if let (Some(c), true) = (s.container, s.in_container(i)) {
            format!("the {name} is {}", in_container_words(&c))
        } else if let Some(j) = (0..s.objects.len()).find(|&j| s.on_block(i, j)) {
            format!("the {name} is on the {}", object_name(&s.objects[j]))
        } else if let Some(c) = s.container {
            let (dx, dy) = (o.pos.0 - c.pos.0, o.pos.1 - c.pos.1);
            let side = if dx.abs() >= dy.abs() {
                if dx < 0.0 {
                    "left of"
                } else {
                    "right of"
                }
            } else if dy < 0.0 {
                "behind"
            } else {
                "in front of"
            };
            format!("the {name} is {side} the {}", container_name(&c))
        } else {
            let (cx, _, hw, _) = s.table().table_rect;
            let side = if o.pos.0 < cx - 0.4 * hw {
                "on the left side of"
            } else if o.pos.0 > cx + 0.4 * hw {
                "on the right side of"
            } else {
                "in the middle of"
            };
            format!("the {name} is {side} the table")
        };
        facts.push(fact);
    }
    if let Some(words) = s.drawer_words() {
        facts.push(format!("the drawer is {words}"));
    }
    if s.holding.is_none() {
        let near = s
            .objects
            .iter()
            .find(|o| dist(o.pos, s.ee) < s.geo.near)
            .map(|o| format!(" next to the {}", object_name(o)))
            .unwrap_or_default();
        let how = if s.closed { "closed" } else { "open" };
        facts.push(format!("the gripper is {how}{near}"));
    }
    let scene = format!(
        "a {} robot arm at a {} table",
        s.geo.arms[s.arm].name,
        s.table().name
    );
    let full = format!("{scene}: {}", facts.join(", "));
    facts.push(scene);
    facts.push(full);
    facts
}

/// The instruction of a task on `s`'s objects.
pub(crate) fn instruction(kind: TaskKind, s: &State) -> String {
    let name = |i: usize| object_name(&s.objects[i]);
    let c = s.container.as_ref();
    match kind {
        TaskKind::PickPlace => {
            let c = c.expect("a container");
            let prep = if c.bowl { "in" } else { "on" };
            format!("put the {} {prep} the {}", name(0), container_name(c))
        }
        TaskKind::TakeOut => {
            let c = c.expect("a container");
            let prep = if c.bowl { "out of" } else { "off" };
            format!("take the {} {prep} the {}", name(0), container_name(c))
        }
        TaskKind::Stack => format!("stack the {} on the {}", name(0), name(1)),
        TaskKind::Sweep => "sweep the objects to the left side of the table".into(),
        TaskKind::DrawerClose => "close the drawer".into(),
        TaskKind::DrawerOpen => "open the drawer".into(),
        TaskKind::DrawerOpenClose => "open the drawer and close it again".into(),
        TaskKind::LiftBack => format!("pick up the {} and put it back where it was", name(0)),
        TaskKind::InOut => {
            let c = c.expect("a container");
            format!(
                "put the {} {} and take it out again",
                name(0),
                in_container_words(c)
            )
        }
    }
}

/// The tasks a single frame can judge, with whether `s` shows them done: for the first two
/// objects, putting each in the container and taking it out (when there is one); stacking
/// the first block on the second; sweeping; opening and closing the drawer. (The tasks whose
/// success depends on the history, like opening and closing again, are not among them.)
pub(crate) fn tasks(s: &State) -> Vec<(String, bool)> {
    let mut out = Vec::new();
    for i in 0..s.objects.len().min(2) {
        if let Some(c) = &s.container {
            let name = object_name(&s.objects[i]);
            let inside = s.in_container(i);
            let free = s.holding != Some(i);
            let (put, take) = if c.bowl {
                ("in", "out of")
            } else {
                ("on", "off")
            };
            let cn = container_name(c);
            out.push((format!("put the {name} {put} the {cn}"), inside));
            out.push((format!("take the {name} {take} the {cn}"), !inside && free));
        }
    }
    let blocks: Vec<usize> = (0..s.objects.len())
        .filter(|&i| !s.objects[i].ball)
        .collect();
    if let [a, b, ..] = blocks[..] {
        let text = format!(
            "stack the {} on the {}",
            object_name(&s.objects[a]),
            object_name(&s.objects[b])
        );
        out.push((text, s.on_block(a, b)));
    }
    if !s.objects.is_empty() {
        out.push((instruction(TaskKind::Sweep, s), s.swept_left()));
    }
    if let Some(words) = s.drawer_words() {
        out.push((instruction(TaskKind::DrawerOpen, s), words == "open"));
        out.push((instruction(TaskKind::DrawerClose, s), words == "closed"));
    }
    out
}

/// One generated trajectory: its task text and its frames (RGB, `w × h`).
pub(crate) struct Episode {
    pub(crate) task: String,
    pub(crate) frames: Vec<Vec<u8>>,
    /// The world's state at every frame (the tests check the controllers with it).
    #[cfg_attr(not(test), allow(dead_code))]
    pub(crate) states: Vec<State>,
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

/// A point on the table at least its gap away from every point of `away` (`(point, gap)`),
/// or the last of `tries` draws when none is.
fn clear_of(
    rng: &mut ChaCha8Rng,
    s: &Scene,
    away: &[((f32, f32), f32)],
    tries: usize,
) -> (f32, f32) {
    clear_spot(rng, s, away, tries).unwrap_or_else(|last| last)
}

/// A point on the table at least its gap away from every point of `away`, in `tries`
/// draws; `Err(the last draw)` when none is.
fn clear_spot(
    rng: &mut ChaCha8Rng,
    s: &Scene,
    away: &[((f32, f32), f32)],
    tries: usize,
) -> Result<(f32, f32), (f32, f32)> {
    let clear = |p: (f32, f32)| away.iter().all(|&(a, gap)| dist(a, p) >= gap);
    let mut p = on_table(rng, s);
    for _ in 0..tries {
        if clear(p) {
            return Ok(p);
        }
        p = on_table(rng, s);
    }
    if clear(p) {
        Ok(p)
    } else {
        Err(p)
    }
}

/// `points`, each with the same `gap`.
fn with_gap(points: &[(f32, f32)], gap: f32) -> Vec<((f32, f32), f32)> {
    points.iter().map(|&p| (p, gap)).collect()
}

/// What objects keep clear of around a drawer at `pos` (its cabinet and its front's
/// travel), each point with the gap an object's centre keeps from it.
fn drawer_area(g: &Geometry, pos: (f32, f32)) -> Vec<((f32, f32), f32)> {
    if g.version == 2 {
        let points: Vec<(f32, f32)> = (0..4).map(|k| (pos.0, pos.1 + 0.06 * k as f32)).collect();
        return with_gap(&points, g.gap_objects);
    }
    // Version 3: both halves of the cabinet and the open drawer, to the handle's furthest.
    let (hw, hd) = g.drawer_half;
    let reach = hd + g.drawer_travel + 0.02;
    let gap = 0.5 * hw + g.ball_r + 0.04;
    let mut out = Vec::new();
    for k in 0..4 {
        let y = pos.1 - hd + (reach + hd) * k as f32 / 3.0;
        out.push(((pos.0 - 0.5 * hw, y), gap));
        out.push(((pos.0 + 0.5 * hw, y), gap));
    }
    out
}

/// Where a container's drawer stands on table `sc`.
fn drawer_spot(g: &Geometry, sc: &Scene) -> (f32, f32) {
    (
        sc.table_rect.0 + g.drawer_offset.0,
        sc.table_rect.1 + g.drawer_offset.1,
    )
}

/// A key pose of the gripper: position and whether it is closed.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Key {
    pos: (f32, f32),
    closed: bool,
}

fn open(pos: (f32, f32)) -> Key {
    Key { pos, closed: false }
}

fn shut(pos: (f32, f32)) -> Key {
    Key { pos, closed: true }
}

/// The start state of a task and its expert's key poses.
fn setup(
    rng: &mut ChaCha8Rng,
    g: &'static Geometry,
    scene: usize,
    arm: usize,
    kind: TaskKind,
) -> (State, Vec<Key>) {
    let sc = &g.scenes[scene];
    let mut palette: Vec<usize> = (0..COLORS.len()).collect();
    for i in (1..palette.len()).rev() {
        palette.swap(i, rng.random_range(0..=i));
    }
    let base = g.arms[arm].base;
    let home = (base.0 + 0.05, base.1 + 0.3);
    let n_objects = if kind == TaskKind::Sweep {
        3
    } else {
        2 + rng.random_range(0..2)
    };
    let has_drawer = matches!(
        kind,
        TaskKind::DrawerClose | TaskKind::DrawerOpen | TaskKind::DrawerOpenClose
    );
    let drawer_pos = drawer_spot(g, sc);
    // Objects keep clear of the drawer and its handle's travel.
    let mut placed: Vec<((f32, f32), f32)> = if has_drawer {
        drawer_area(g, drawer_pos)
    } else {
        Vec::new()
    };
    let mut objects = Vec::new();
    for &color in &palette[..n_objects] {
        let pos = clear_of(rng, sc, &placed, g.tries);
        placed.push((pos, g.gap_objects));
        objects.push(Object {
            color,
            ball: rng.random_bool(0.5),
            pos,
        });
    }
    let uses_container = matches!(
        kind,
        TaskKind::PickPlace | TaskKind::TakeOut | TaskKind::InOut
    );
    let container = uses_container.then(|| {
        let away: Vec<((f32, f32), f32)> =
            placed.iter().map(|&(p, _)| (p, g.gap_container)).collect();
        Container {
            bowl: rng.random_bool(0.5),
            pos: clear_of(rng, sc, &away, g.tries),
        }
    });
    if let Some(c) = container {
        placed.push((c.pos, g.gap_container));
    }
    let drawer = has_drawer.then(|| Drawer {
        pos: drawer_pos,
        open: if kind == TaskKind::DrawerClose {
            g.drawer_travel
        } else {
            0.0
        },
        front: g.drawer_half.1,
        held: false,
    });
    if matches!(kind, TaskKind::Stack | TaskKind::LiftBack) {
        objects[0].ball = false;
        objects[1].ball = false;
    }
    if kind == TaskKind::Sweep {
        let cy = sc.table_rect.1;
        let j = g.jitter_sweep;
        for o in objects.iter_mut() {
            o.pos.1 = cy + rng.random_range(-j..j);
        }
    }
    if kind == TaskKind::TakeOut {
        let c = container.expect("set above").pos;
        let j = g.jitter_takeout;
        objects[0].pos = (c.0 + rng.random_range(-j..j), c.1 + rng.random_range(-j..j));
    }
    let o = objects[0].pos;
    let state = State {
        geo: g,
        scene,
        arm,
        objects,
        container,
        drawer,
        ee: home,
        closed: false,
        holding: None,
    };
    // Where an object may be let go of, away from everything else (version 2: from every
    // object, the one moved included, and the container's centre at one gap).
    let release_spot = |rng: &mut ChaCha8Rng, gap: f32| {
        let mut away: Vec<(f32, f32)> = placed.iter().map(|&(p, _)| p).collect();
        if g.version == 2 {
            // As through vita 0.2: the take-out spot kept clear of the objects and the
            // object's own start, the aside spot of the objects (not of a container).
            if kind == TaskKind::TakeOut {
                away.retain(|&p| Some(p) != container.map(|c| c.pos));
                away.push(o);
            }
            return clear_of(rng, sc, &with_gap(&away, gap), g.tries);
        }
        let mut keep: Vec<((f32, f32), f32)> =
            placed.iter().filter(|&&(p, _)| p != o).copied().collect();
        keep.push((o, g.gap_release));
        for k in keep.iter_mut() {
            k.1 = k.1.max(gap);
        }
        clear_of(rng, sc, &keep, g.tries)
    };
    let keys = match kind {
        TaskKind::PickPlace => {
            let t = container.expect("a container").pos;
            vec![open(home), open(o), shut(o), shut(t), open(t)]
        }
        TaskKind::TakeOut => {
            let to = release_spot(rng, g.gap_release);
            vec![open(home), open(o), shut(o), shut(to), open(to)]
        }
        TaskKind::Stack => {
            let b = state.objects[1].pos;
            let top = (b.0, b.1 - g.stack_offset);
            vec![open(home), open(o), shut(o), shut(top), open(top)]
        }
        TaskKind::Sweep => {
            let (cx, cy, hw, _) = sc.table_rect;
            vec![
                shut(home),
                shut((cx + hw * g.sweep_keys.0, cy)),
                shut((cx + hw * g.sweep_keys.1, cy)),
            ]
        }
        TaskKind::DrawerClose | TaskKind::DrawerOpen => {
            let d = state.drawer.expect("a drawer");
            let h = d.handle();
            let dy = if kind == TaskKind::DrawerOpen {
                g.drawer_travel
            } else {
                -g.drawer_travel
            };
            let to = (h.0, h.1 + dy);
            vec![open(home), open(h), shut(h), shut(to), open(to)]
        }
        TaskKind::DrawerOpenClose => {
            let h = state.drawer.expect("a drawer").handle();
            let out = (h.0, h.1 + g.drawer_travel);
            vec![
                open(home),
                open(h),
                shut(h),
                shut(out),
                shut(h),
                open(h),
                open(home),
            ]
        }
        TaskKind::LiftBack => {
            let aside = release_spot(rng, g.gap_container);
            vec![
                open(home),
                open(o),
                shut(o),
                shut(aside),
                shut(o),
                open(o),
                open(home),
            ]
        }
        TaskKind::InOut => {
            let t = container.expect("a container").pos;
            vec![
                open(home),
                open(o),
                shut(o),
                shut(t),
                open(t),
                shut(t),
                shut(o),
                open(o),
                open(home),
            ]
        }
    };
    (state, keys)
}

/// A fraction `f` of the way from `o` to `t` drawn from `range`; in version 3 cut short so
/// that what is let go there lies a clear gap outside the container at `t`.
fn short_of(
    rng: &mut ChaCha8Rng,
    g: &Geometry,
    o: (f32, f32),
    t: (f32, f32),
    range: (f32, f32),
) -> (f32, f32) {
    let (lo, mut hi) = range;
    if g.version >= 3 {
        let d = dist(o, t).max(1e-3);
        hi = hi.min(1.0 - g.gap_container / d).max(0.0);
    }
    let f = if hi > lo {
        rng.random_range(lo..hi)
    } else {
        rng.random_range(0.0..1.0) * hi
    };
    lerp(o, t, f)
}

/// A non-expert's key poses for putting object 0 in the container: one to three of missing
/// the grasp and retrying, dropping the object on the way (then picking it up again or
/// giving up), long pauses, taking the wrong object first (then the right one, or not),
/// moving away from the goal and back, and stopping short.
fn scripted_keys(rng: &mut ChaCha8Rng, state: &State, home: (f32, f32)) -> Vec<Key> {
    let g = state.geo;
    let scene = state.table();
    let o = state.objects[0].pos;
    let t = state.container.expect("a container").pos;
    let mut faults = [false; 6];
    for _ in 0..rng.random_range(1..=3) {
        faults[rng.random_range(0..6)] = true;
    }
    let [missed, drop, pause, wrong, away, short] = faults;
    let mut keys = vec![open(home)];
    let finish = |mut keys: Vec<Key>, rng: &mut ChaCha8Rng| {
        if pause {
            let at = rng.random_range(1..keys.len());
            let k = keys[at];
            for _ in 0..rng.random_range(2..=3) {
                keys.insert(at, k);
            }
        }
        keys
    };
    if wrong && state.objects.len() > 1 {
        let w = state.objects[1].pos;
        keys.extend([open(w), shut(w), shut(t), open(t)]);
        if rng.random_bool(0.5) {
            keys.push(open(home));
            return finish(keys, rng);
        }
    }
    if missed {
        let a = rng.random_range(0.0..std::f32::consts::TAU);
        let r = rng.random_range(g.miss.0..g.miss.1);
        let near = (o.0 + r * a.cos(), o.1 + r * a.sin());
        keys.extend([open(near), shut(near), open(near)]);
    }
    keys.extend([open(o), shut(o)]);
    if away {
        let far = clear_of(rng, scene, &with_gap(&[o, t], g.gap_away), g.tries);
        keys.extend([shut(far), shut(lerp(o, t, 0.2))]);
    }
    let mid = short_of(rng, g, o, t, (0.35, 0.65));
    if drop {
        keys.extend([shut(mid), open(mid)]);
        if rng.random_bool(0.5) {
            keys.push(open(home));
            return finish(keys, rng);
        }
        keys.push(shut(mid));
    }
    if short {
        let stop = short_of(rng, g, o, t, (0.3, 0.7));
        keys.extend([shut(stop), open(stop)]);
        return finish(keys, rng);
    }
    keys.extend([shut(t), open(t)]);
    finish(keys, rng)
}

/// The number of frames of a trajectory over `segments` key segments: `len` for four segments
/// (the pick-and-place expert's), more for longer plans so that every motion and pause takes
/// about the same time, at most `cap`.
fn frames_for(len: usize, segments: usize, cap: usize) -> usize {
    (len * segments).div_ceil(4).clamp(len, cap.max(len))
}

/// Generates one episode of world `g` of `len` frames (or more for plans longer than the
/// pick-and-place expert's, up to `cap`).
#[allow(clippy::too_many_arguments)]
pub(crate) fn episode(
    rng: &mut ChaCha8Rng,
    g: &'static Geometry,
    scene: usize,
    arm: usize,
    kind: TaskKind,
    behaviour: Behaviour,
    len: usize,
    cap: usize,
    (w, h): (usize, usize),
    noise: i16,
) -> Episode {
    let (mut state, expert) = setup(rng, g, scene, arm, kind);
    let task = instruction(kind, &state);
    let keys = match behaviour {
        Behaviour::Expert => expert,
        Behaviour::Scripted => scripted_keys(rng, &state, expert[0].pos),
    };
    let segments = keys.len() - 1;
    let frames = if kind == TaskKind::PickPlace && behaviour == Behaviour::Expert {
        len
    } else {
        frames_for(len, segments, cap)
    };
    state.closed = keys[0].closed;
    let mut out = Vec::with_capacity(frames);
    let mut states = Vec::with_capacity(frames);
    for t in 0..frames {
        let u = t as f32 / (frames - 1).max(1) as f32 * segments as f32;
        let seg = (u.floor() as usize).min(segments - 1);
        let frac = smoothstep(u - seg as f32);
        let (a, b) = (keys[seg], keys[seg + 1]);
        let ee = lerp(a.pos, b.pos, frac);
        let closed = if frac < 0.5 { a.closed } else { b.closed };
        state.step(ee, closed, kind == TaskKind::Sweep && b.pos.0 < a.pos.0);
        out.push(render(rng, &state, (w, h), noise));
        states.push(state.clone());
    }
    Episode {
        task,
        frames: out,
        states,
    }
}

/// A random state of world `g` for the pretraining corpus: any scene and arm, one to three
/// objects (some in the container, some stacked, one perhaps in the gripper), a container
/// and a drawer each present or not, the gripper anywhere over the table, open or closed.
/// In version 3 at most one object is in the container, every other lies a clear gap from
/// everything, and an object with no clear spot is left out.
pub(crate) fn random_state(rng: &mut ChaCha8Rng, g: &'static Geometry) -> State {
    let v3 = g.version >= 3;
    let scene = rng.random_range(0..g.scenes.len());
    let arm = rng.random_range(0..g.arms.len());
    let sc = &g.scenes[scene];
    let mut palette: Vec<usize> = (0..COLORS.len()).collect();
    for i in (1..palette.len()).rev() {
        palette.swap(i, rng.random_range(0..=i));
    }
    let container = rng.random_bool(0.6).then(|| Container {
        bowl: rng.random_bool(0.5),
        pos: on_table(rng, sc),
    });
    let drawer_pos = drawer_spot(g, sc);
    let drawer = rng.random_bool(0.35).then(|| Drawer {
        pos: drawer_pos,
        open: match rng.random_range(0..3) {
            0 => 0.0,
            1 => g.drawer_travel,
            _ => rng.random_range(0.0..g.drawer_travel),
        },
        front: g.drawer_half.1,
        held: false,
    });
    // Version 3: the container where the drawer is not.
    let container = match (container, drawer, v3) {
        (Some(c), Some(_), true) => {
            let away = drawer_area(g, drawer_pos)
                .into_iter()
                .map(|(p, gap)| (p, gap + g.container_r - g.ball_r))
                .collect::<Vec<_>>();
            clear_spot(rng, sc, &away, g.tries)
                .ok()
                .map(|pos| Container { pos, ..c })
        }
        (c, _, _) => c,
    };
    let mut placed: Vec<((f32, f32), f32)> = container
        .iter()
        .map(|c| (c.pos, if v3 { g.gap_container } else { g.gap_random }))
        .collect();
    if drawer.is_some() {
        if v3 {
            placed.extend(drawer_area(g, drawer_pos));
        } else {
            let points: Vec<(f32, f32)> = drawer_area(g, drawer_pos)
                .into_iter()
                .map(|(p, _)| p)
                .collect();
            placed.extend(with_gap(&points, g.gap_random));
        }
    }
    let mut objects: Vec<Object> = Vec::new();
    let mut inside = 0;
    for &color in &palette[..rng.random_range(1..=3)] {
        let pos = match (container, rng.random_bool(0.3)) {
            (Some(c), true) if !v3 || inside == 0 => {
                inside += 1;
                let j = g.jitter_in;
                (
                    c.pos.0 + rng.random_range(-j..j),
                    c.pos.1 + rng.random_range(-j..j),
                )
            }
            _ if v3 => match clear_spot(rng, sc, &placed, g.tries) {
                Ok(p) => p,
                Err(_) if objects.is_empty() => match container {
                    // No clear spot for the only object: it goes in the container.
                    Some(c) => c.pos,
                    None => on_table(rng, sc),
                },
                Err(_) => continue,
            },
            _ => clear_of(rng, sc, &placed, g.tries),
        };
        placed.push((pos, if v3 { g.gap_objects } else { g.gap_random }));
        objects.push(Object {
            color,
            ball: rng.random_bool(0.5),
            pos,
        });
    }
    if v3 {
        // A stack in a quarter of the states with two objects (both made blocks), where
        // the top block stays a clear gap from the container.
        if objects.len() >= 2 && rng.random_bool(0.25) {
            let b = objects[1].pos;
            let top = (b.0, b.1 - g.stack_offset);
            if container.is_none_or(|c| dist(c.pos, top) >= g.gap_container) {
                objects[0].pos = top;
                objects[0].ball = false;
                objects[1].ball = false;
            }
        }
    } else if objects.len() >= 2 && !objects[0].ball && !objects[1].ball && rng.random_bool(0.3) {
        let b = objects[1].pos;
        objects[0].pos = (b.0, b.1 - g.stack_offset);
    }
    let holding = rng
        .random_bool(0.25)
        .then(|| rng.random_range(0..objects.len()));
    let ee = match holding {
        Some(i) => objects[i].pos,
        None if rng.random_bool(0.3) => {
            let o = objects[rng.random_range(0..objects.len())].pos;
            let j = g.jitter_near;
            (o.0 + rng.random_range(-j..j), o.1 + rng.random_range(-j..j))
        }
        None => on_table(rng, sc),
    };
    State {
        geo: g,
        scene,
        arm,
        objects,
        container,
        drawer,
        ee,
        closed: holding.is_some() || rng.random_bool(0.4),
        holding,
    }
}

/// Draws a state (`w × h` RGB) with camera noise from `rng`.
pub(crate) fn render(
    rng: &mut ChaCha8Rng,
    s: &State,
    (w, h): (usize, usize),
    noise: i16,
) -> Vec<u8> {
    let mut c = if s.geo.version == 2 {
        draw_v2(s, (w, h))
    } else {
        draw_v3(s, (w, h))
    };
    c.noise(rng, noise);
    c.data
}

/// The elbow of a two-link arm reaching for `ee` (elbow-up inverse kinematics).
fn elbow(arm: &Embodiment, ee: (f32, f32)) -> (f32, f32) {
    let (l1, l2) = arm.links;
    let (dx, dy) = (ee.0 - arm.base.0, ee.1 - arm.base.1);
    let d = dx.hypot(dy).clamp(1e-3, l1 + l2 - 1e-3);
    let cos_elbow = ((d * d - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)).clamp(-1.0, 1.0);
    let elbow_angle = cos_elbow.acos();
    let shoulder = dy.atan2(dx) - (l2 * elbow_angle.sin()).atan2(l1 + l2 * elbow_angle.cos());
    (
        arm.base.0 + l1 * shoulder.cos(),
        arm.base.1 + l1 * shoulder.sin(),
    )
}

/// World version 2's drawing, unchanged since vita 0.2.
fn draw_v2(s: &State, (w, h): (usize, usize)) -> Canvas {
    let g = s.geo;
    let scene = &g.scenes[s.scene];
    let arm = &g.arms[s.arm];
    let px = |p: (f32, f32)| project(g, arm, p, (w, h));
    let len = |l: f32| l * w as f32 * arm.camera.2;
    let mut c = Canvas::new(w, h, scene.background);
    let (tx, ty, thw, thh) = scene.table_rect;
    let (cx, cy) = px((tx, ty));
    c.rect(cx, cy, len(thw), len(thh), scene.table);
    if let Some(d) = &s.drawer {
        let (dx, dy) = px((d.pos.0, d.pos.1 + d.open / 2.0));
        c.rect(dx, dy, len(0.08), len(0.05 + d.open / 2.0), [110, 80, 50]);
        let (hx, hy) = px(d.handle());
        c.rect(hx, hy, len(0.03), len(0.008), [40, 40, 40]);
    }
    if let Some(k) = &s.container {
        let (bx, by) = px(k.pos);
        if k.bowl {
            c.ring(bx, by, len(0.06), len(0.015), [240, 240, 240]);
        } else {
            c.disc(bx, by, len(0.06), [225, 225, 215]);
        }
    }
    // The objects on the table (a block on another after it), the arm, then the held object
    // between the fingers, over the arm's last link.
    let mut order: Vec<usize> = (0..s.objects.len())
        .filter(|&i| s.holding != Some(i))
        .collect();
    order.sort_by_key(|&i| (0..s.objects.len()).any(|j| s.on_block(i, j)));
    let draw = |c: &mut Canvas, o: &Object| {
        let (x, y) = px(o.pos);
        let color = COLORS[o.color].1;
        if o.ball {
            c.disc(x, y, len(0.025), color);
        } else {
            c.rect(x, y, len(0.023), len(0.023), color);
        }
    };
    for i in order {
        draw(&mut c, &s.objects[i]);
    }
    let ee = s.ee;
    let el = elbow(arm, ee);
    c.segment(px(arm.base), px(el), len(arm.link_width), arm.color);
    c.segment(px(el), px(ee), len(arm.link_width * 0.8), arm.color);
    if let Some(i) = s.holding {
        draw(&mut c, &s.objects[i]);
    }
    let spread = if s.closed { 0.012 } else { 0.03 };
    for fx in [-spread, spread] {
        c.segment(
            px((ee.0 + fx, ee.1 - 0.01)),
            px((ee.0 + fx, ee.1 + 0.03)),
            len(0.01),
            [60, 60, 60],
        );
    }
    c
}

/// `color` darkened to `f` of itself.
fn shade(color: Rgb, f: f32) -> Rgb {
    color.map(|v| (v as f32 * f) as u8)
}

/// World version 3's drawing: every fact a task depends on is geometry several patches
/// across. Objects have a dark outline (a stacked block reads as a second block); a bowl is a
/// white rim around a grey floor, a plate a flat disc with a rim line; a held object is drawn
/// lifted over its shadow, between fingers closed on it; an open drawer shows its dark inside
/// between the cabinet and its front.
fn draw_v3(s: &State, (w, h): (usize, usize)) -> Canvas {
    let g = s.geo;
    let scene = &g.scenes[s.scene];
    let arm = &g.arms[s.arm];
    let px = |p: (f32, f32)| project(g, arm, p, (w, h));
    let len = |l: f32| l * w as f32 * arm.camera.2 / g.view.1;
    let mut c = Canvas::new(w, h, scene.background);
    let (tx, ty, thw, thh) = scene.table_rect;
    let (cx, cy) = px((tx, ty));
    c.rect(cx, cy, len(thw), len(thh), scene.table);
    if let Some(d) = &s.drawer {
        let (hw, hd) = g.drawer_half;
        let wood = [120, 85, 50];
        let (x, y) = px(d.pos);
        c.rect(x, y, len(hw), len(hd), shade(wood, 0.8));
        if d.open > 0.0 {
            // The pulled-out box: side walls and a dark inside, up to its front.
            let (ix, iy) = px((d.pos.0, d.pos.1 + hd + d.open / 2.0));
            c.rect(ix, iy, len(hw * 0.9), len(d.open / 2.0), wood);
            c.rect(ix, iy, len(hw * 0.75), len(d.open / 2.0), [35, 25, 18]);
        }
        let (fx, fy) = px((d.pos.0, d.pos.1 + hd + d.open));
        c.rect(fx, fy, len(hw), len(0.015), shade(wood, 1.3));
        let (hx, hy) = px(d.handle());
        c.rect(hx, hy, len(0.05), len(0.012), [30, 30, 30]);
    }
    if let Some(k) = &s.container {
        let (bx, by) = px(k.pos);
        if k.bowl {
            c.disc(bx, by, len(g.container_r), [245, 245, 245]);
            c.disc(bx, by, len(g.container_r - g.rim), [150, 155, 165]);
        } else {
            c.disc(bx, by, len(g.container_r), [215, 215, 200]);
            c.ring(
                bx,
                by,
                len(g.container_r - 0.012),
                len(0.008),
                [150, 150, 140],
            );
        }
    }
    let mut order: Vec<usize> = (0..s.objects.len())
        .filter(|&i| s.holding != Some(i))
        .collect();
    order.sort_by_key(|&i| (0..s.objects.len()).any(|j| s.on_block(i, j)));
    let outline = len(0.01);
    let draw = |c: &mut Canvas, o: &Object, at: (f32, f32)| {
        let (x, y) = px(at);
        let color = COLORS[o.color].1;
        if o.ball {
            c.disc(x, y, len(g.ball_r) + outline, [25, 25, 25]);
            c.disc(x, y, len(g.ball_r), color);
        } else {
            let r = len(g.block_half);
            c.rect(x, y, r + outline, r + outline, [25, 25, 25]);
            c.rect(x, y, r, r, color);
        }
    };
    for i in order {
        draw(&mut c, &s.objects[i], s.objects[i].pos);
    }
    let ee = s.ee;
    // A held object floats `lift` above its shadow on the table; the gripper holds it there.
    let hand = match s.holding {
        Some(_) => (ee.0, ee.1 - g.lift),
        None => ee,
    };
    if s.holding.is_some() {
        let (x, y) = px(ee);
        c.disc(x, y, len(g.ball_r), shade(scene.table, 0.5));
    }
    let el = elbow(arm, hand);
    c.segment(px(arm.base), px(el), len(arm.link_width), arm.color);
    c.segment(px(el), px(hand), len(arm.link_width * 0.8), arm.color);
    if let Some(i) = s.holding {
        draw(&mut c, &s.objects[i], hand);
    }
    let (open_spread, closed_spread, holding_spread) = g.fingers;
    let spread = match (s.closed, s.holding) {
        (false, _) => open_spread,
        (true, None) => closed_spread,
        (true, Some(_)) => holding_spread,
    };
    let (up, down) = g.finger_extent;
    for fx in [-spread, spread] {
        c.segment(
            px((hand.0 + fx, hand.1 - up)),
            px((hand.0 + fx, hand.1 + down)),
            len(g.finger_width),
            [60, 60, 60],
        );
    }
    c
}

/// The pixel position of a world point in a `w × h` frame of `arm`'s camera.
pub(crate) fn project(
    g: &Geometry,
    arm: &Embodiment,
    p: (f32, f32),
    (w, h): (usize, usize),
) -> (f32, f32) {
    let (ox, oy, zoom) = arm.camera;
    let ((vx, vy), span) = g.view;
    let sc = w as f32 * zoom / span;
    (
        ((p.0 - vx) * sc) + w as f32 / 2.0 + ox * w as f32,
        ((p.1 - vy) * sc) + h as f32 / 2.0 + oy * w as f32,
    )
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    const SIZE: (usize, usize) = (128, 96);

    fn rgb_at(frame: &[u8], s: &State, p: (f32, f32)) -> Rgb {
        let (x, y) = project(s.geo, &s.geo.arms[s.arm], p, SIZE);
        let i = (y as usize * SIZE.0 + x as usize) * 3;
        [frame[i], frame[i + 1], frame[i + 2]]
    }

    fn has(caps: &[String], text: &str) -> bool {
        caps.iter().any(|c| c == text)
    }

    fn done(s: &State, text: &str) -> bool {
        let all = tasks(s);
        all.iter()
            .find(|(t, _)| t == text)
            .unwrap_or_else(|| panic!("no task {text:?} in {all:?}"))
            .1
    }

    /// A red ball in a bowl, a blue block left of it, the gripper open far away.
    fn ball_in_bowl() -> State {
        let bowl = (0.45, 0.5);
        State {
            geo: &V2,
            scene: 0,
            arm: 0,
            objects: vec![
                Object {
                    color: 0,
                    ball: true,
                    pos: bowl,
                },
                Object {
                    color: 2,
                    ball: false,
                    pos: (0.3, 0.52),
                },
            ],
            container: Some(Container {
                bowl: true,
                pos: bowl,
            }),
            drawer: None,
            ee: (0.75, 0.3),
            closed: false,
            holding: None,
        }
    }

    #[test]
    fn captions_and_tasks_say_what_the_frame_shows() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let mut s = ball_in_bowl();
        let frame = render(&mut rng, &s, SIZE, 0);
        assert_eq!(rgb_at(&frame, &s, s.objects[0].pos), COLORS[0].1);
        assert_eq!(rgb_at(&frame, &s, s.objects[1].pos), COLORS[2].1);
        let caps = captions(&s);
        for fact in [
            "the red ball is in the bowl",
            "the blue block is left of the bowl",
            "the gripper is open",
            "a white robot arm at a brown table",
        ] {
            assert!(has(&caps, fact), "{fact:?} not in {caps:?}");
        }
        let full = caps.last().unwrap();
        assert!(
            caps[..caps.len() - 2]
                .iter()
                .all(|c| full.contains(c.as_str())),
            "{full}"
        );
        assert!(done(&s, "put the red ball in the bowl"));
        assert!(!done(&s, "take the red ball out of the bowl"));
        assert!(!done(&s, "put the blue block in the bowl"));
        assert!(done(&s, "take the blue block out of the bowl"));

        // Grasp the ball: it is in the gripper, drawn over the arm, and no longer in the bowl.
        s.step(s.objects[0].pos, false, false);
        s.step(s.objects[0].pos, true, false);
        assert_eq!(s.holding, Some(0));
        s.step((0.62, 0.55), true, false);
        let frame = render(&mut rng, &s, SIZE, 0);
        assert_eq!(s.objects[0].pos, (0.62, 0.55));
        assert_eq!(rgb_at(&frame, &s, s.ee), COLORS[0].1);
        let caps = captions(&s);
        assert!(
            has(&caps, "the gripper is holding the red ball"),
            "{caps:?}"
        );
        assert!(!caps.iter().any(|c| c.starts_with("the gripper is open")));
        assert!(!done(&s, "put the red ball in the bowl"));
        assert!(
            !done(&s, "take the red ball out of the bowl"),
            "still in the gripper"
        );
        // Let go right of the bowl.
        s.step((0.62, 0.55), false, false);
        let caps = captions(&s);
        assert!(has(&caps, "the red ball is right of the bowl"), "{caps:?}");
        assert!(done(&s, "take the red ball out of the bowl"));
    }

    #[test]
    fn a_grasp_that_misses_takes_nothing_and_a_closed_gripper_passing_by_takes_nothing() {
        let mut s = ball_in_bowl();
        let ball = s.objects[0].pos;
        s.step((ball.0 + 0.07, ball.1), true, false);
        assert_eq!(s.holding, None);
        s.step(ball, true, false);
        assert_eq!(s.holding, None, "only closing grasps");
        s.step(ball, false, false);
        s.step(ball, true, false);
        assert_eq!(s.holding, Some(0));
    }

    #[test]
    fn drawer_captions_follow_the_drawer() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut s = ball_in_bowl();
        s.drawer = Some(Drawer {
            pos: (0.75, 0.33),
            open: 0.0,
            front: V2.drawer_half.1,
            held: false,
        });
        for (open, words) in [
            (0.0, "closed"),
            (0.06, "half open"),
            (V2.drawer_travel, "open"),
        ] {
            s.drawer.as_mut().unwrap().open = open;
            let caps = captions(&s);
            assert!(has(&caps, &format!("the drawer is {words}")), "{caps:?}");
            assert_eq!(done(&s, "open the drawer"), words == "open");
            assert_eq!(done(&s, "close the drawer"), words == "closed");
            // The handle is drawn where the drawer's state puts it.
            let frame = render(&mut rng, &s, SIZE, 0);
            let handle = s.drawer.unwrap().handle();
            assert_eq!(rgb_at(&frame, &s, handle), [40, 40, 40], "{words}");
        }
    }

    #[test]
    fn random_states_are_drawn_as_described() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (mut held, mut inside) = (0, 0);
        for _ in 0..400 {
            let s = random_state(&mut rng, &V2);
            let frame = render(&mut rng, &s, SIZE, 0);
            let caps = captions(&s);
            assert!(caps.last().unwrap().starts_with(&caps[caps.len() - 2]));
            if let Some(i) = s.holding {
                held += 1;
                let name = object_name(&s.objects[i]);
                assert!(has(&caps, &format!("the gripper is holding the {name}")));
                assert_eq!(rgb_at(&frame, &s, s.ee), COLORS[s.objects[i].color].1);
            }
            for (i, o) in s.objects.iter().enumerate() {
                let name = object_name(o);
                let said = caps.iter().any(|c| {
                    c == &format!("the {name} is in the bowl")
                        || c == &format!("the {name} is on the plate")
                });
                assert_eq!(said, s.in_container(i), "{caps:?}");
                inside += said as usize;
            }
        }
        assert!(held > 50 && inside > 50, "held {held}, inside {inside}");
    }

    fn run_in(g: &'static Geometry, kind: TaskKind, behaviour: Behaviour, seed: u64) -> Episode {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let size = (128, 128 * g.aspect.0 / g.aspect.1);
        episode(
            &mut rng,
            g,
            (seed % 4) as usize,
            0,
            kind,
            behaviour,
            18,
            48,
            size,
            0,
        )
    }

    #[test]
    fn experts_start_undone_and_finish_done() {
        use TaskKind::*;
        for (g, kind) in [&V2, &V3].into_iter().flat_map(|g| {
            [PickPlace, TakeOut, Stack, Sweep, DrawerOpen, DrawerClose].map(|k| (g, k))
        }) {
            for seed in 0..20 {
                let ep = run_in(g, kind, Behaviour::Expert, seed);
                let (first, last) = (&ep.states[0], ep.states.last().unwrap());
                assert!(!done(first, &ep.task), "{kind:?} {seed}: {}", ep.task);
                assert!(
                    done(last, &ep.task),
                    "{kind:?} {seed}: {} {last:?}",
                    ep.task
                );
                assert_eq!(ep.frames.len(), 18);
            }
        }
    }

    #[test]
    fn revisit_tasks_end_where_they_began() {
        use TaskKind::*;
        for (g, kind) in [&V2, &V3]
            .into_iter()
            .flat_map(|g| [DrawerOpenClose, LiftBack, InOut].map(|k| (g, k)))
        {
            for seed in 0..10 {
                let ep = run_in(g, kind, Behaviour::Expert, seed);
                let (first, last) = (&ep.states[0], ep.states.last().unwrap());
                let mid = &ep.states[ep.states.len() / 2];
                assert_eq!(first.ee, last.ee, "{kind:?}");
                assert_eq!(first.closed, last.closed);
                for (a, b) in first.objects.iter().zip(&last.objects) {
                    assert!(dist(a.pos, b.pos) < 1e-4, "{kind:?} {seed}: {a:?} {b:?}");
                }
                let open = |s: &State| s.drawer.map_or(0.0, |d| d.open);
                assert!((open(first) - open(last)).abs() < 1e-4, "{kind:?} {seed}");
                assert_ne!(first, mid, "{kind:?}: something happens in between");
                assert!(ep.frames.len() > 18, "longer plans take more frames");
            }
        }
    }

    #[test]
    fn the_scripted_controller_fails_often_and_takes_longer() {
        for g in [&V2, &V3] {
            let mut failed = 0;
            let mut longer = 0;
            for seed in 0..60 {
                let ep = run_in(g, TaskKind::PickPlace, Behaviour::Scripted, seed);
                failed += !done(ep.states.last().unwrap(), &ep.task) as usize;
                longer += (ep.frames.len() > 18) as usize;
            }
            assert!(
                (10..=50).contains(&failed),
                "v{}: {failed} of 60 failed",
                g.version
            );
            assert!(longer > 30, "v{}: {longer} of 60 longer", g.version);
        }
    }

    // World version 3: the facts a task depends on are geometry, checked on rendered frames.

    const SQUARE: (usize, usize) = (128, 128);

    /// The pixel centres of exactly `color` in a noiseless `SQUARE` frame.
    fn pixels(frame: &[u8], color: Rgb) -> Vec<(f32, f32)> {
        frame
            .chunks(3)
            .enumerate()
            .filter(|(_, p)| *p == color)
            .map(|(i, _)| ((i % SQUARE.0) as f32 + 0.5, (i / SQUARE.0) as f32 + 0.5))
            .collect()
    }

    /// Width and height of the box around `px`.
    fn extent(px: &[(f32, f32)]) -> (f32, f32) {
        let span = |f: fn(&(f32, f32)) -> f32| {
            let v: Vec<f32> = px.iter().map(f).collect();
            v.iter().cloned().fold(f32::MIN, f32::max) - v.iter().cloned().fold(f32::MAX, f32::min)
                + 1.0
        };
        (span(|p| p.0), span(|p| p.1))
    }

    fn centroid(px: &[(f32, f32)]) -> (f32, f32) {
        let n = px.len() as f32;
        (
            px.iter().map(|p| p.0).sum::<f32>() / n,
            px.iter().map(|p| p.1).sum::<f32>() / n,
        )
    }

    /// Pixels per world unit of arm `arm`'s camera in a `SQUARE` frame.
    fn scale(arm: usize) -> f32 {
        SQUARE.0 as f32 * V3.arms[arm].camera.2 / V3.view.1
    }

    fn v3_scene() -> State {
        State {
            geo: &V3,
            scene: 0,
            arm: 0,
            objects: vec![
                Object {
                    color: 0,
                    ball: true,
                    pos: (0.25, 0.6),
                },
                Object {
                    color: 2,
                    ball: false,
                    pos: (0.5, 0.65),
                },
            ],
            container: Some(Container {
                bowl: true,
                pos: (0.3, 0.3),
            }),
            drawer: Some(Drawer {
                pos: (0.74, 0.19),
                open: 0.0,
                front: V3.drawer_half.1,
                held: false,
            }),
            ee: (0.2, 0.75),
            closed: false,
            holding: None,
        }
    }

    #[test]
    fn version_3_draws_objects_containers_and_the_drawer_several_patches_across() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let s = v3_scene();
        let frame = render(&mut rng, &s, SQUARE, 0);
        // In a 128-pixel frame (the shipped encoder's input size, patches of 16): objects
        // more than a patch across, the container and the drawer two and more.
        let (bw, bh) = extent(&pixels(&frame, COLORS[0].1));
        assert!(bw >= 17.0 && bh >= 17.0, "ball {bw} x {bh} px");
        let (kw, kh) = extent(&pixels(&frame, COLORS[2].1));
        assert!(kw >= 16.0 && kh >= 16.0, "block {kw} x {kh} px");
        let (rw, rh) = extent(&pixels(&frame, [245, 245, 245]));
        assert!(rw >= 40.0 && rh >= 40.0, "bowl {rw} x {rh} px");
        let front = pixels(&frame, shade([120, 85, 50], 1.3));
        let (dw, _) = extent(&front);
        assert!(dw >= 32.0, "drawer {dw} px wide");
        // Version 2 drew the same ball 6 pixels across.
        let mut v2 = ball_in_bowl();
        v2.objects[1].color = 0;
        v2.objects.truncate(1);
        v2.container = None;
        let old = render(&mut rng, &v2, SIZE, 0);
        let (ow, _) = extent(
            &old.chunks(3)
                .enumerate()
                .filter(|(_, p)| *p == COLORS[0].1)
                .map(|(i, _)| ((i % 128) as f32, 0.0))
                .collect::<Vec<_>>(),
        );
        assert!(ow <= 7.0, "{ow}");
    }

    /// Every object that is not held is either inside the container's rim or a clear gap
    /// (at least 4 pixels) outside it, on rendered frames of corpus states and of the
    /// experts' and scripted controller's trajectories; and the state's rule agrees.
    #[test]
    fn version_3_draws_in_and_on_as_inside_the_rim_or_a_clear_gap_away() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut states: Vec<State> = (0..600).map(|_| random_state(&mut rng, &V3)).collect();
        for seed in 0..30 {
            for (kind, b) in [
                (TaskKind::PickPlace, Behaviour::Expert),
                (TaskKind::TakeOut, Behaviour::Expert),
                (TaskKind::InOut, Behaviour::Expert),
                (TaskKind::PickPlace, Behaviour::Scripted),
            ] {
                states.extend(run_in(&V3, kind, b, seed).states);
            }
        }
        let (mut inside, mut outside) = (0, 0);
        for s in &states {
            let Some(k) = s.container else { continue };
            let frame = render(&mut rng, s, SQUARE, 0);
            let sc = scale(s.arm);
            let c = project(&V3, &V3.arms[s.arm], k.pos, SQUARE);
            let (r, rim) = (V3.container_r * sc, V3.rim * sc);
            for (i, o) in s.objects.iter().enumerate() {
                if s.holding == Some(i) {
                    continue;
                }
                let px = pixels(&frame, COLORS[o.color].1);
                if px.len() < 20 {
                    continue; // under the arm
                }
                let far = px.iter().map(|&p| dist(p, c)).fold(f32::MIN, f32::max);
                let near = px.iter().map(|&p| dist(p, c)).fold(f32::MAX, f32::min);
                if s.in_container(i) {
                    inside += 1;
                    assert!(
                        far <= r - rim + 1.5,
                        "in, yet out to {far} px of a {r} px container: {s:?}"
                    );
                } else {
                    outside += 1;
                    assert!(
                        near >= r + 4.0,
                        "out, yet {near} px from the centre of a {r} px container: {s:?}"
                    );
                }
            }
        }
        assert!(inside > 300 && outside > 300, "in {inside}, out {outside}");
    }

    #[test]
    fn version_3_lifts_a_held_object_over_its_shadow_and_stacks_a_block_half_over_another() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (mut held, mut stacked) = (0, 0);
        for _ in 0..800 {
            let s = random_state(&mut rng, &V3);
            let frame = render(&mut rng, &s, SQUARE, 0);
            let sc = scale(s.arm);
            let arm = &V3.arms[s.arm];
            if let Some(i) = s.holding {
                let px = pixels(&frame, COLORS[s.objects[i].color].1);
                let at = project(&V3, arm, s.objects[i].pos, SQUARE);
                let (x, y) = centroid(&px);
                assert!(
                    (x - at.0).abs() < 2.0 && (at.1 - y - V3.lift * sc).abs() < 2.0,
                    "held at {x},{y}; on the table at {at:?}"
                );
                let shadow = pixels(&frame, shade(V3.scenes[s.scene].table, 0.5));
                assert!(shadow.len() >= 20, "{} shadow pixels", shadow.len());
                held += 1;
            }
            for a in 0..s.objects.len() {
                for b in 0..s.objects.len() {
                    if !s.on_block(a, b) || s.holding == Some(b) {
                        continue;
                    }
                    let (top, below) = (
                        pixels(&frame, COLORS[s.objects[a].color].1),
                        pixels(&frame, COLORS[s.objects[b].color].1),
                    );
                    let full = (2.0 * V3.block_half * sc).powi(2);
                    if (top.len() as f32) < 0.6 * full || (below.len() as f32) < 0.25 * full {
                        continue; // under the arm
                    }
                    let dy = centroid(&below).1 - centroid(&top).1;
                    assert!(dy > 0.5 * V3.stack_offset * sc, "top {dy} px above");
                    stacked += 1;
                }
            }
        }
        assert!(held > 100 && stacked > 20, "held {held}, stacked {stacked}");
    }

    #[test]
    fn version_3_shows_an_open_drawer_dark_inside() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut s = v3_scene();
        let sc = scale(0);
        for (open, words) in [
            (0.0, "closed"),
            (0.075, "half open"),
            (V3.drawer_travel, "open"),
        ] {
            s.drawer.as_mut().unwrap().open = open;
            let frame = render(&mut rng, &s, SQUARE, 0);
            let dark = pixels(&frame, [35, 25, 18]).len() as f32;
            // The inside, up to the drawer's front panel.
            let want = 2.0 * V3.drawer_half.0 * 0.75 * sc * (open - 0.015f32).max(0.0) * sc;
            assert!(
                (dark - want).abs() <= 0.25 * want + 4.0,
                "{words}: {dark} dark pixels, {want} expected"
            );
            assert!(has(&captions(&s), &format!("the drawer is {words}")));
            let handle = s.drawer.unwrap().handle();
            let p = project(&V3, &V3.arms[0], handle, SQUARE);
            let i = (p.1 as usize * SQUARE.0 + p.0 as usize) * 3;
            assert_eq!(
                frame[i..i + 3],
                [30, 30, 30],
                "{words}: the handle where the state puts it"
            );
        }
    }
}
