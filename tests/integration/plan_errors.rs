//! One test per kind of track-plan error, asserting the whole message: file, line, element, problem.

#![allow(
    clippy::unwrap_used,
    reason = "a test fails loudly on the first surprise"
)]

use yardmaster::plan::{PlanError, TrackGraph, parse_layout};

/// A stem, one left-hand switch (straight leg and a 600 mm / 30° branch), three buffer stops.
const FIXTURE: &str = r#"[layout]
name = "fixture"

[plate]
outline = [[0, 0], [3000, 0], [3000, 1000], [0, 1000]]

[room]
outline = [[-500, -500], [3500, -500], [3500, 1500], [-500, 1500]]

[[node]]
id = "a"
x_mm = 100.0
y_mm = 200.0
heading_deg = 0.0

[[node]]
id = "w"
x_mm = 600.0
y_mm = 200.0
heading_deg = 0.0

[[node]]
id = "b"
x_mm = 1600.0
y_mm = 200.0
heading_deg = 0.0

[[node]]
id = "c"
x_mm = 900.0
y_mm = 280.3847577293368
heading_deg = 30.0

[[edge]]
id = "stem"
from = "a"
to = "w"
segments = [{ straight = { length_mm = 500.0 } }]

[[edge]]
id = "straight"
from = "w"
to = "b"
segments = [{ straight = { length_mm = 1000.0 } }]

[[edge]]
id = "branch"
from = "w"
to = "c"
segments = [{ arc = { radius_mm = 600.0, angle_deg = 30.0 } }]

[[switch]]
id = "W1"
node = "w"
legs = { straight = "straight", left = "branch" }

[[buffer_stop]]
node = "a"

[[buffer_stop]]
node = "b"

[[buffer_stop]]
node = "c"

[[track]]
name = "main"
edges = ["stem", "straight"]

[[track]]
name = "siding"
edges = ["branch"]

[[place]]
name = "main-stop"
track = "main"
s_mm = 1200.0
"#;

fn parse(text: &str) -> Result<TrackGraph, PlanError> {
    parse_layout("fixture.toml", text)
}

fn error_of(text: &str) -> String {
    match parse(text) {
        Ok(_) => panic!("the plan should have been refused"),
        Err(e) => e.to_string(),
    }
}

fn changed(from: &str, to: &str) -> String {
    assert!(FIXTURE.contains(from), "fixture lacks {from:?}");
    FIXTURE.replacen(from, to, 1)
}

#[test]
fn the_fixture_is_valid() {
    let graph = parse(FIXTURE).unwrap();
    let summary = graph.summary();
    assert_eq!(
        (summary.edges, summary.switches, summary.three_way_switches),
        (3, 1, 0)
    );
    assert_eq!(summary.buffer_stops, 3);
}

#[test]
fn syntax_error() {
    let e = error_of(&changed("x_mm = 600.0", "x_mm = = 600.0"));
    assert!(
        e.starts_with("fixture.toml:18: invalid TOML: extra `=`"),
        "{e}"
    );
    assert!(!e.contains('\n'), "one line: {e}");
}

#[test]
fn unknown_field() {
    let e = error_of(&changed("length_mm = 500.0", "lenght_mm = 500.0"));
    assert!(e.starts_with("fixture.toml:38: invalid TOML: unexpected keys in table: lenght_mm, available keys: length_mm"), "{e}");
}

#[test]
fn unknown_reference() {
    assert_eq!(
        error_of(&changed("to = \"b\"", "to = \"n99\"")),
        "fixture.toml:40: edge \"straight\": unknown node \"n99\""
    );
}

#[test]
fn duplicate_id() {
    assert_eq!(
        error_of(&changed("id = \"b\"", "id = \"w\"")),
        "fixture.toml:22: node \"w\": duplicate node \"w\" (first defined on line 16)"
    );
}

#[test]
fn bad_value() {
    assert_eq!(
        error_of(&changed("radius_mm = 600.0", "radius_mm = -600.0")),
        "fixture.toml:46: edge \"branch\": radius_mm = -600: must be positive and finite"
    );
}

#[test]
fn no_segments() {
    assert_eq!(
        error_of(&changed(
            "segments = [{ straight = { length_mm = 500.0 } }]",
            "segments = []"
        )),
        "fixture.toml:34: edge \"stem\": has no segments"
    );
}

#[test]
fn gap_at_a_joint() {
    assert_eq!(
        error_of(&changed("x_mm = 1600.0", "x_mm = 1600.34")),
        "fixture.toml:40: edge \"straight\": ends 0.340 mm from node \"b\" (the limit is 0.1 mm)"
    );
}

#[test]
fn kink_at_a_joint() {
    assert_eq!(
        error_of(&changed("heading_deg = 30.0", "heading_deg = 31.5")),
        "fixture.toml:46: edge \"branch\": meets node \"c\" at 0.0262 rad to its axis, a kink (the limit is 0.01 rad)"
    );
}

#[test]
fn node_that_is_not_a_switch() {
    let text = changed(
        "[[switch]]\nid = \"W1\"\nnode = \"w\"\nlegs = { straight = \"straight\", left = \"branch\" }\n",
        "",
    );
    assert_eq!(
        error_of(&text),
        "fixture.toml:16: node \"w\": has 2 edge ends on its + side but is not a switch"
    );
}

#[test]
fn leg_not_at_the_switch_node() {
    assert_eq!(
        error_of(&changed("node = \"w\"\nlegs", "node = \"b\"\nlegs")),
        "fixture.toml:52: switch \"W1\": leg \"left\" names edge \"branch\", which has no end at node \"b\""
    );
}

#[test]
fn legs_on_both_sides() {
    assert_eq!(
        error_of(&changed(
            "straight = \"straight\", left",
            "straight = \"stem\", left"
        )),
        "fixture.toml:52: switch \"W1\": legs \"left\" and \"straight\" leave the node on different sides"
    );
}

#[test]
fn switch_with_an_unlisted_leg() {
    let extra = r#"
[[node]]
id = "d"
x_mm = 900.0
y_mm = 119.6152422706632
heading_deg = -30.0

[[edge]]
id = "extra"
from = "w"
to = "d"
segments = [{ arc = { radius_mm = 600.0, angle_deg = -30.0 } }]

[[buffer_stop]]
node = "d"
"#;
    let e = error_of(&format!("{FIXTURE}{extra}"));
    assert_eq!(
        e,
        "fixture.toml:52: switch \"W1\": needs 2 legs' worth of ends on the legs' side and one stem opposite; found 3 and 1"
    );
}

#[test]
fn switch_with_one_leg() {
    assert_eq!(
        error_of(&changed(
            "legs = { straight = \"straight\", left = \"branch\" }",
            "legs = { straight = \"straight\" }"
        )),
        "fixture.toml:52: switch \"W1\": has 1 legs; a switch has two (two-way) or three (three-way)"
    );
}

#[test]
fn buffer_stop_on_a_switch() {
    assert_eq!(
        error_of(&changed(
            "[[buffer_stop]]\nnode = \"a\"",
            "[[buffer_stop]]\nnode = \"w\""
        )),
        "fixture.toml:57: buffer stop at node \"w\": is a switch point and has a buffer stop"
    );
}

#[test]
fn loose_track_end() {
    assert_eq!(
        error_of(&changed("[[buffer_stop]]\nnode = \"c\"\n", "")),
        "fixture.toml:28: node \"c\": is a track end without a buffer stop"
    );
}

#[test]
fn buffer_stop_not_at_a_track_end() {
    let extra = "\n[[node]]\nid = \"lonely\"\nx_mm = 50.0\ny_mm = 50.0\nheading_deg = 0.0\n";
    assert_eq!(
        error_of(&format!("{FIXTURE}{extra}")),
        "fixture.toml:79: node \"lonely\": has no edge ends"
    );
    let doubled = changed(
        "[[buffer_stop]]\nnode = \"b\"",
        "[[buffer_stop]]\nnode = \"a\"",
    );
    assert_eq!(
        error_of(&doubled),
        "fixture.toml:60: buffer stop \"a\": duplicate buffer stop \"a\" (first defined on line 57)"
    );
}

#[test]
fn track_that_does_not_follow_through() {
    assert_eq!(
        error_of(&changed(
            "edges = [\"stem\", \"straight\"]",
            "edges = [\"branch\", \"straight\"]"
        )),
        "fixture.toml:66: track \"main\": edges \"branch\" and \"straight\" do not follow one another through a node"
    );
    assert_eq!(
        error_of(&changed("edges = [\"branch\"]", "edges = []")),
        "fixture.toml:70: track \"siding\": lists no edges"
    );
}

#[test]
fn place_outside_its_track() {
    assert_eq!(
        error_of(&changed("s_mm = 1200.0", "s_mm = 1600.0")),
        "fixture.toml:74: place \"main-stop\": s_mm = 1600 lies outside its track \"main\" (0 to 1500.0 mm)"
    );
}

#[test]
fn place_named_like_a_track() {
    assert_eq!(
        error_of(&changed("name = \"main-stop\"", "name = \"siding\"")),
        "fixture.toml:74: place \"siding\": duplicate name (a track has it) \"siding\" (first defined on line 70)"
    );
}

#[test]
fn outline_with_too_few_points() {
    assert_eq!(
        error_of(&changed(
            "outline = [[0, 0], [3000, 0], [3000, 1000], [0, 1000]]",
            "outline = [[0, 0], [3000, 0]]"
        )),
        "fixture.toml:5: plate: outline has 2 points; at least 3 are needed"
    );
}

#[test]
fn errors_never_panic_on_garbage() {
    for text in [
        "",
        "[[edge]]",
        "[layout]\nname = 3",
        "\u{0}\u{1}",
        &FIXTURE[..FIXTURE.len() / 2],
    ] {
        assert!(parse(text).is_err());
    }
}
