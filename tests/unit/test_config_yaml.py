"""YAML reading: plain data, the line of every key, duplicate keys and syntax errors reported."""

from __future__ import annotations

from cfswarm.config.yamlsource import format_path, load_yaml

TEXT = """\
fleet:
  name: a
drones:
  - name: cf01
    uri: radio://0/80/2M/E7E7E7E701
  - {name: cf02, start_m: [1, 2]}
"""


def test_data_and_lines() -> None:
    doc, problems = load_yaml(TEXT, "f.yaml")
    assert problems == []
    assert doc.data == {"fleet": {"name": "a"},
                        "drones": ({"name": "cf01", "uri": "radio://0/80/2M/E7E7E7E701"},
                                   {"name": "cf02", "start_m": (1, 2)})}
    assert doc.line_of(("fleet", "name")) == 2
    assert doc.line_of(("drones", 0)) == 4
    assert doc.line_of(("drones", 0, "uri")) == 5
    assert doc.line_of(("drones", 1, "start_m", 1)) == 6
    # A key that is not in the file: the line of its nearest ancestor.
    assert doc.line_of(("drones", 1, "altitude_m")) == 6
    assert doc.line_of(("nothere",)) == 1


def test_duplicate_keys_are_reported_with_both_lines_and_the_first_kept() -> None:
    doc, problems = load_yaml("a: 1\nb:\n  c: 2\n  c: 3\na: 4\n", "f.yaml")
    assert [str(p) for p in problems] == [
        "f.yaml:4 b.c: duplicate key (first given on line 3)",
        "f.yaml:5 a: duplicate key (first given on line 1)",
    ]
    assert doc.data == {"a": 1, "b": {"c": 2}}


def test_syntax_error_has_a_line_and_no_data() -> None:
    doc, problems = load_yaml("a: 1\nb: [1, 2\nc: 3\n", "f.yaml")
    assert doc.data is None
    assert len(problems) == 1
    assert problems[0].line == 3
    assert problems[0].message.startswith("not valid YAML")


def test_python_tags_are_refused() -> None:
    doc, problems = load_yaml("a: !!python/object/apply:os.system ['true']\n", "f.yaml")
    assert doc.data is None
    assert problems[0].line == 1 and "not valid YAML" in problems[0].message


def test_merge_keys_and_non_string_keys_are_reported() -> None:
    doc, problems = load_yaml("base: &b {x: 1}\nother:\n  <<: *b\n  y: 2\n3: three\n", "f.yaml")
    assert [(p.line, p.key_path) for p in problems] == [(3, "other"), (5, "")]
    assert "merge keys" in problems[0].message
    assert "must be a string" in problems[1].message
    assert doc.data == {"base": {"x": 1}, "other": {"y": 2}}


def test_empty_document() -> None:
    doc, problems = load_yaml("# only a comment\n", "f.yaml")
    assert doc.data is None and problems == []


def test_format_path() -> None:
    assert format_path(()) == ""
    assert format_path(("drones", 2, "uri")) == "drones[2].uri"
    assert format_path(("arena", "x_m", 1)) == "arena.x_m[1]"
