//! The README against the code: its scenario reference is exactly what
//! `formica keys` prints, and every command `formica --help` lists has a
//! heading with an example under *Commands*.

use std::time::Duration;

use crate::util;

const BEGIN: &str = "<!-- scenario-keys:begin -->\n";
const END: &str = "<!-- scenario-keys:end -->";

/// Set, the scenario reference test writes the generated table into the
/// README instead of failing.
const BLESS: &str = "FORMICA_BLESS";

fn readme_path() -> std::path::PathBuf {
    util::root().join("README.md")
}

fn readme() -> String {
    std::fs::read_to_string(readme_path()).expect("read README.md")
}

/// The lines from `heading` (a whole line) to the next `## ` heading.
fn section<'a>(text: &'a str, heading: &str) -> &'a str {
    let start = text
        .find(&format!("\n{heading}\n"))
        .unwrap_or_else(|| panic!("README.md has no `{heading}` section"))
        + 1;
    let end = text[start + heading.len()..]
        .find("\n## ")
        .map_or(text.len(), |i| start + heading.len() + i + 1);
    &text[start..end]
}

/// Byte range of the generated block: after the begin marker, up to the end one.
fn marked_block(text: &str) -> std::ops::Range<usize> {
    let start = text
        .find(BEGIN)
        .unwrap_or_else(|| panic!("README.md has no `{}` line", BEGIN.trim_end()))
        + BEGIN.len();
    let end = text[start..]
        .find(END)
        .map(|i| start + i)
        .unwrap_or_else(|| panic!("README.md has no `{END}` line after the begin marker"));
    start..end
}

#[test]
fn scenario_reference_is_the_generated_one() {
    let text = readme();
    let reference = section(&text, "## Scenario reference");
    assert!(
        reference.contains(BEGIN) && reference.contains(END),
        "the scenario-keys markers belong in the README's `## Scenario reference` section"
    );
    let block = marked_block(&text);
    let generated = protocol::keys::markdown();
    if text[block.clone()] == generated {
        return;
    }
    if std::env::var_os(BLESS).is_some() {
        let mut blessed = text.clone();
        blessed.replace_range(block, &generated);
        std::fs::write(readme_path(), blessed).expect("write README.md");
        return;
    }
    panic!(
        "README.md's scenario reference is not what protocol/src/keys.rs generates: \
         run `formica keys` and paste its output between the `{}` and `{END}` lines, \
         or regenerate it in place with `{BLESS}=1 cargo test -p formica-tests --test tests readme`",
        BEGIN.trim_end()
    );
}

#[test]
fn keys_command_prints_the_reference() {
    let out = util::formica_run(&["keys"], Duration::from_secs(60));
    assert!(out.status.success(), "formica keys: {}", util::stderr(&out));
    assert_eq!(
        String::from_utf8_lossy(&out.stdout),
        protocol::keys::markdown()
    );
}

/// The commands `formica --help` lists, without `help` itself (hidden ones
/// are not listed).
fn listed_commands(help: &str) -> Vec<String> {
    help.lines()
        .skip_while(|l| l.trim() != "Commands:")
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        .filter_map(|l| l.split_whitespace().next())
        .filter(|name| *name != "help")
        .map(str::to_string)
        .collect()
}

/// What follows the `### \`formica NAME…` heading, up to the next heading.
fn command_entry<'a>(commands: &'a str, name: &str) -> Option<&'a str> {
    let heading = format!("### `formica {name}");
    let mut offset = 0;
    let mut start = None;
    for line in commands.split_inclusive('\n') {
        offset += line.len();
        // `formica run …` must not count as a heading of `formica r`.
        if line
            .strip_prefix(&heading)
            .is_some_and(|rest| rest.starts_with([' ', '`']))
        {
            start = Some(offset);
            break;
        }
    }
    let body = &commands[start?..];
    let end = body.find("\n### ").map_or(body.len(), |i| i + 1);
    Some(&body[..end])
}

/// Whether a ```sh block in `entry` runs `formica NAME`.
fn has_example(entry: &str, name: &str) -> bool {
    let invocation = format!("formica {name}");
    let mut in_sh = false;
    for line in entry.lines() {
        let line = line.trim();
        if line.starts_with("```") {
            in_sh = !in_sh && line == "```sh";
        } else if in_sh
            && line
                .strip_prefix(&invocation)
                .is_some_and(|r| r.is_empty() || r.starts_with(' '))
        {
            return true;
        }
    }
    false
}

#[test]
fn every_command_has_a_heading_and_an_example() {
    let help = util::formica_run(&["--help"], Duration::from_secs(60));
    assert!(
        help.status.success(),
        "formica --help: {}",
        util::stderr(&help)
    );
    let help = String::from_utf8_lossy(&help.stdout);
    let names = listed_commands(&help);
    assert!(
        names.iter().any(|n| n == "run"),
        "found no commands in `formica --help`:\n{help}"
    );
    let text = readme();
    let commands = section(&text, "## Commands");
    let mut problems = Vec::new();
    for name in &names {
        match command_entry(commands, name) {
            None => problems.push(format!("no heading \"### `formica {name} …`\"")),
            Some(entry) if !has_example(entry, name) => problems.push(format!(
                "`formica {name}` has no example (a ```sh block running `formica {name}`)"
            )),
            Some(_) => {}
        }
    }
    assert!(
        problems.is_empty(),
        "README.md's Commands section:\n  {}",
        problems.join("\n  ")
    );
}
