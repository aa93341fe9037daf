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
#[derive(Debug, Clone, Copy)]
pub(crate) struct Scene {
    name: &'static str,
    background: Rgb,
    table: Rgb,
    /// Table rectangle: center x, center y, half width, half height.
    table_rect: (f32, f32, f32, f32),
}

/// The four training scenes, then two held-out ones (new backgrounds and layouts).
pub(crate) const SCENES: [Scene; 6] = [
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

/// How the robot looks and where the camera is.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Embodiment {
    name: &'static str,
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

/// A drawer: its body's position and how far it is pulled out (0 closed .. [`DRAWER_TRAVEL`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Drawer {
    pub(crate) pos: (f32, f32),
    pub(crate) open: f32,
    /// The gripper holds its handle.
    pub(crate) held: bool,
}

/// How far a drawer opens.
pub(crate) const DRAWER_TRAVEL: f32 = 0.12;
/// An object closer than this to a container's centre is in it.
const IN_CONTAINER: f32 = 0.045;
/// The gripper grasps an object (or the drawer's handle) closer than this when it closes.
const GRASP: f32 = 0.04;

impl Drawer {
    fn handle(&self) -> (f32, f32) {
        (self.pos.0, self.pos.1 + 0.06 + self.open)
    }
}

/// Everything a frame shows: the scene, the arm, the objects, the container and drawer (when
/// present) and the gripper. [`render`] draws it; [`captions`] and [`tasks`] say it in words.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct State {
    /// Index into [`SCENES`].
    pub(crate) scene: usize,
    /// Index into [`ARMS`].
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
                .filter(|&(_, d)| d < GRASP)
                .min_by(|a, b| a.1.total_cmp(&b.1));
            self.holding = near.map(|(i, _)| i);
            if let Some(d) = &mut self.drawer {
                d.held = self.holding.is_none() && dist(d.handle(), ee) < GRASP;
            }
        }
        if let Some(i) = self.holding {
            self.objects[i].pos = ee;
        }
        if let Some(d) = &mut self.drawer {
            if d.held {
                d.open = (ee.1 - d.pos.1 - 0.06).clamp(0.0, DRAWER_TRAVEL);
            }
        }
        if sweeping && closed {
            // Everything the gripper passed over since the last frame is pushed ahead of it.
            for o in self.objects.iter_mut() {
                if (o.pos.1 - ee.1).abs() < 0.06 && o.pos.0 < from.0 + 0.03 && o.pos.0 > ee.0 - 0.06
                {
                    o.pos.0 = ee.0 - 0.06;
                }
            }
        }
    }

    fn table(&self) -> &Scene {
        &SCENES[self.scene]
    }

    /// Whether object `i` is in the container (and not in the gripper).
    pub(crate) fn in_container(&self, i: usize) -> bool {
        self.holding != Some(i)
            && self
                .container
                .is_some_and(|c| dist(c.pos, self.objects[i].pos) < IN_CONTAINER)
    }

    /// Whether object `i` is a block sitting on block `j` (and not in the gripper).
    pub(crate) fn on_block(&self, i: usize, j: usize) -> bool {
        let (a, b) = (self.objects[i], self.objects[j]);
        i != j
            && !a.ball
            && !b.ball
            && self.holding != Some(i)
            && dist(a.pos, (b.pos.0, b.pos.1 - 0.03)) < 0.02
    }

    /// Whether every object lies on the left part of the table (the sweep's goal).
    fn swept_left(&self) -> bool {
        let (cx, _, hw, _) = self.table().table_rect;
        !self.objects.is_empty() && self.objects.iter().all(|o| o.pos.0 < cx - 0.4 * hw)
    }

    /// The drawer's state in words.
    fn drawer_words(&self) -> Option<&'static str> {
        self.drawer.map(|d| {
            if d.open < 0.03 {
                "closed"
            } else if d.open < 0.09 {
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
            .find(|o| dist(o.pos, s.ee) < 0.07)
            .map(|o| format!(" next to the {}", object_name(o)))
            .unwrap_or_default();
        let how = if s.closed { "closed" } else { "open" };
        facts.push(format!("the gripper is {how}{near}"));
    }
    let scene = format!(
        "a {} robot arm at a {} table",
        ARMS[s.arm].name,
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

/// A point on the table at least `gap` away from every point of `away`.
fn clear_of(rng: &mut ChaCha8Rng, s: &Scene, away: &[(f32, f32)], gap: f32) -> (f32, f32) {
    let mut p = on_table(rng, s);
    for _ in 0..32 {
        if away.iter().all(|&a| dist(a, p) >= gap) {
            break;
        }
        p = on_table(rng, s);
    }
    p
}

/// Points along a drawer at `pos` and its handle's travel, for [`clear_of`].
fn drawer_area(pos: (f32, f32)) -> Vec<(f32, f32)> {
    (0..4).map(|k| (pos.0, pos.1 + 0.06 * k as f32)).collect()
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
fn setup(rng: &mut ChaCha8Rng, scene: usize, arm: usize, kind: TaskKind) -> (State, Vec<Key>) {
    let sc = &SCENES[scene];
    let mut palette: Vec<usize> = (0..COLORS.len()).collect();
    for i in (1..palette.len()).rev() {
        palette.swap(i, rng.random_range(0..=i));
    }
    let base = ARMS[arm].base;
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
    let drawer_pos = (sc.table_rect.0 + 0.25, sc.table_rect.1 - 0.12);
    // Objects keep clear of the drawer and its handle's travel.
    let mut placed: Vec<(f32, f32)> = if has_drawer {
        drawer_area(drawer_pos)
    } else {
        Vec::new()
    };
    let mut objects = Vec::new();
    for &color in &palette[..n_objects] {
        let pos = clear_of(rng, sc, &placed, 0.09);
        placed.push(pos);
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
    let container = uses_container.then(|| Container {
        bowl: rng.random_bool(0.5),
        pos: clear_of(rng, sc, &placed, 0.12),
    });
    let drawer = has_drawer.then(|| Drawer {
        pos: drawer_pos,
        open: if kind == TaskKind::DrawerClose {
            DRAWER_TRAVEL
        } else {
            0.0
        },
        held: false,
    });
    if matches!(kind, TaskKind::Stack | TaskKind::LiftBack) {
        objects[0].ball = false;
        objects[1].ball = false;
    }
    if kind == TaskKind::Sweep {
        let cy = sc.table_rect.1;
        for o in objects.iter_mut() {
            o.pos.1 = cy + rng.random_range(-0.05..0.05);
        }
    }
    if kind == TaskKind::TakeOut {
        let c = container.expect("set above").pos;
        objects[0].pos = (
            c.0 + rng.random_range(-0.015..0.015),
            c.1 + rng.random_range(-0.015..0.015),
        );
    }
    let o = objects[0].pos;
    let state = State {
        scene,
        arm,
        objects,
        container,
        drawer,
        ee: home,
        closed: false,
        holding: None,
    };
    let keys = match kind {
        TaskKind::PickPlace => {
            let t = container.expect("a container").pos;
            vec![open(home), open(o), shut(o), shut(t), open(t)]
        }
        TaskKind::TakeOut => {
            let mut away = placed.clone();
            away.push(o);
            let to = clear_of(rng, sc, &away, 0.15);
            vec![open(home), open(o), shut(o), shut(to), open(to)]
        }
        TaskKind::Stack => {
            let b = state.objects[1].pos;
            let top = (b.0, b.1 - 0.03);
            vec![open(home), open(o), shut(o), shut(top), open(top)]
        }
        TaskKind::Sweep => {
            let (cx, cy, hw, _) = sc.table_rect;
            vec![
                shut(home),
                shut((cx + hw * 0.9, cy)),
                shut((cx - hw * 0.7, cy)),
            ]
        }
        TaskKind::DrawerClose | TaskKind::DrawerOpen => {
            let d = state.drawer.expect("a drawer");
            let h = d.handle();
            let dy = if kind == TaskKind::DrawerOpen {
                DRAWER_TRAVEL
            } else {
                -DRAWER_TRAVEL
            };
            let to = (h.0, h.1 + dy);
            vec![open(home), open(h), shut(h), shut(to), open(to)]
        }
        TaskKind::DrawerOpenClose => {
            let h = state.drawer.expect("a drawer").handle();
            let out = (h.0, h.1 + DRAWER_TRAVEL);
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
            let aside = clear_of(rng, sc, &placed, 0.12);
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

/// A non-expert's key poses for putting object 0 in the container: one to three of missing
/// the grasp and retrying, dropping the object on the way (then picking it up again or
/// giving up), long pauses, taking the wrong object first (then the right one, or not),
/// moving away from the goal and back, and stopping short.
fn scripted_keys(rng: &mut ChaCha8Rng, state: &State, scene: &Scene, home: (f32, f32)) -> Vec<Key> {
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
        let r = rng.random_range(0.055..0.08);
        let near = (o.0 + r * a.cos(), o.1 + r * a.sin());
        keys.extend([open(near), shut(near), open(near)]);
    }
    keys.extend([open(o), shut(o)]);
    if away {
        let far = clear_of(rng, scene, &[o, t], 0.25);
        keys.extend([shut(far), shut(lerp(o, t, 0.2))]);
    }
    let mid = lerp(o, t, rng.random_range(0.35..0.65));
    if drop {
        keys.extend([shut(mid), open(mid)]);
        if rng.random_bool(0.5) {
            keys.push(open(home));
            return finish(keys, rng);
        }
        keys.push(shut(mid));
    }
    if short {
        let stop = lerp(o, t, rng.random_range(0.3..0.7));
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

/// Generates one episode of `len` frames (or more for plans longer than the pick-and-place
/// expert's, up to `cap`).
#[allow(clippy::too_many_arguments)]
pub(crate) fn episode(
    rng: &mut ChaCha8Rng,
    scene: usize,
    arm: usize,
    kind: TaskKind,
    behaviour: Behaviour,
    len: usize,
    cap: usize,
    (w, h): (usize, usize),
    noise: i16,
) -> Episode {
    let (mut state, expert) = setup(rng, scene, arm, kind);
    let task = instruction(kind, &state);
    let keys = match behaviour {
        Behaviour::Expert => expert,
        Behaviour::Scripted => scripted_keys(rng, &state, &SCENES[scene], expert[0].pos),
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

/// A random state for the pretraining corpus: any scene and arm, one to three objects
/// (some in the container, some stacked, one perhaps in the gripper), a container and a
/// drawer each present or not, the gripper anywhere over the table, open or closed.
pub(crate) fn random_state(rng: &mut ChaCha8Rng) -> State {
    let scene = rng.random_range(0..SCENES.len());
    let arm = rng.random_range(0..ARMS.len());
    let sc = &SCENES[scene];
    let mut palette: Vec<usize> = (0..COLORS.len()).collect();
    for i in (1..palette.len()).rev() {
        palette.swap(i, rng.random_range(0..=i));
    }
    let container = rng.random_bool(0.6).then(|| Container {
        bowl: rng.random_bool(0.5),
        pos: on_table(rng, sc),
    });
    let drawer_pos = (sc.table_rect.0 + 0.25, sc.table_rect.1 - 0.12);
    let drawer = rng.random_bool(0.35).then(|| Drawer {
        pos: drawer_pos,
        open: match rng.random_range(0..3) {
            0 => 0.0,
            1 => DRAWER_TRAVEL,
            _ => rng.random_range(0.0..DRAWER_TRAVEL),
        },
        held: false,
    });
    let mut placed: Vec<(f32, f32)> = container.iter().map(|c| c.pos).collect();
    if drawer.is_some() {
        placed.extend(drawer_area(drawer_pos));
    }
    let mut objects: Vec<Object> = Vec::new();
    for &color in &palette[..rng.random_range(1..=3)] {
        let pos = match (container, rng.random_bool(0.3)) {
            (Some(c), true) => (
                c.pos.0 + rng.random_range(-0.02..0.02),
                c.pos.1 + rng.random_range(-0.02..0.02),
            ),
            _ => clear_of(rng, sc, &placed, 0.08),
        };
        placed.push(pos);
        objects.push(Object {
            color,
            ball: rng.random_bool(0.5),
            pos,
        });
    }
    if objects.len() >= 2 && !objects[0].ball && !objects[1].ball && rng.random_bool(0.3) {
        let b = objects[1].pos;
        objects[0].pos = (b.0, b.1 - 0.03);
    }
    let holding = rng
        .random_bool(0.25)
        .then(|| rng.random_range(0..objects.len()));
    let ee = match holding {
        Some(i) => objects[i].pos,
        None if rng.random_bool(0.3) => {
            let o = objects[rng.random_range(0..objects.len())].pos;
            (
                o.0 + rng.random_range(-0.05..0.05),
                o.1 + rng.random_range(-0.05..0.05),
            )
        }
        None => on_table(rng, sc),
    };
    State {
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
    let scene = &SCENES[s.scene];
    let arm = &ARMS[s.arm];
    let px = |p: (f32, f32)| project(arm, p, (w, h));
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
    // Two-link arm from the base to the gripper (elbow-up inverse kinematics).
    let ee = s.ee;
    let (l1, l2) = arm.links;
    let (dx, dy) = (ee.0 - arm.base.0, ee.1 - arm.base.1);
    let d = dx.hypot(dy).clamp(1e-3, l1 + l2 - 1e-3);
    let cos_elbow = ((d * d - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)).clamp(-1.0, 1.0);
    let elbow_angle = cos_elbow.acos();
    let shoulder = dy.atan2(dx) - (l2 * elbow_angle.sin()).atan2(l1 + l2 * elbow_angle.cos());
    let elbow = (
        arm.base.0 + l1 * shoulder.cos(),
        arm.base.1 + l1 * shoulder.sin(),
    );
    c.segment(px(arm.base), px(elbow), len(arm.link_width), arm.color);
    c.segment(px(elbow), px(ee), len(arm.link_width * 0.8), arm.color);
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
    c.noise(rng, noise);
    c.data
}

/// The pixel position of a world point in a `w × h` frame of `arm`'s camera.
pub(crate) fn project(arm: &Embodiment, p: (f32, f32), (w, h): (usize, usize)) -> (f32, f32) {
    let (ox, oy, zoom) = arm.camera;
    let sc = w as f32 * zoom;
    (
        ((p.0 - 0.5) * sc) + w as f32 / 2.0 + ox * w as f32,
        ((p.1 - 0.375) * sc) + h as f32 / 2.0 + oy * w as f32,
    )
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    const SIZE: (usize, usize) = (128, 96);

    fn rgb_at(frame: &[u8], s: &State, p: (f32, f32)) -> Rgb {
        let (x, y) = project(&ARMS[s.arm], p, SIZE);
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
            held: false,
        });
        for (open, words) in [
            (0.0, "closed"),
            (0.06, "half open"),
            (DRAWER_TRAVEL, "open"),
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
            let s = random_state(&mut rng);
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

    fn run(kind: TaskKind, behaviour: Behaviour, seed: u64) -> Episode {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        episode(
            &mut rng,
            (seed % 4) as usize,
            0,
            kind,
            behaviour,
            18,
            48,
            SIZE,
            0,
        )
    }

    #[test]
    fn experts_start_undone_and_finish_done() {
        use TaskKind::*;
        for kind in [PickPlace, TakeOut, Stack, Sweep, DrawerOpen, DrawerClose] {
            for seed in 0..20 {
                let ep = run(kind, Behaviour::Expert, seed);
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
        for kind in [DrawerOpenClose, LiftBack, InOut] {
            for seed in 0..10 {
                let ep = run(kind, Behaviour::Expert, seed);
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
        let mut failed = 0;
        let mut longer = 0;
        for seed in 0..60 {
            let ep = run(TaskKind::PickPlace, Behaviour::Scripted, seed);
            failed += !done(ep.states.last().unwrap(), &ep.task) as usize;
            longer += (ep.frames.len() > 18) as usize;
        }
        assert!((10..=50).contains(&failed), "{failed} of 60 failed");
        assert!(longer > 30, "{longer} of 60 longer");
    }
}
