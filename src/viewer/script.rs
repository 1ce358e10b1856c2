//! `view --script FILE`: one command a line, `#` starts a comment. Parsing is checked
//! whole before the window opens, so a typo on line 40 fails at once with its line.
//!
//! ```text
//! size W H              window inner size
//! camera AZ EL DIST     absolute, as --camera
//! orbit DAZ DEL         relative
//! zoom F                distance × F
//! tf PRESET|FILE        as --tf
//! opacity LO HI MAX     as --opacity LO:HI:MAX
//! alpha-thres A
//! method amr|octree|full
//! blend composite|mip|minip   as --blend (re-bricks with the mode's relevance)
//! slices N
//! shade on|off          headlight shading (the panel's checkbox)
//! wait N                present N frames
//! screenshot PATH
//! quit
//! ```

use std::path::PathBuf;

use crate::core::bricking::Method;
use crate::core::{Blend, Orbit};

/// One script command.
#[derive(Clone, Debug, PartialEq)]
pub enum Command {
    Size(u32, u32),
    Camera(Orbit),
    Orbit(f32, f32),
    Zoom(f32),
    Tf(String),
    Opacity(f32, f32, f32),
    AlphaThres(f32),
    Method(Method),
    Blend(Blend),
    Slices(u32),
    Shade(bool),
    Wait(u32),
    Screenshot(PathBuf),
    Quit,
}

impl Command {
    /// True for the commands that change the colormap or bricking (re-brick).
    pub fn is_edit(&self) -> bool {
        matches!(
            self,
            Command::Tf(_)
                | Command::Opacity(..)
                | Command::AlphaThres(_)
                | Command::Method(_)
                | Command::Blend(_)
        )
    }
}

/// A parsed script line.
#[derive(Clone, Debug, PartialEq)]
pub struct Line {
    /// 1-based line number.
    pub number: usize,
    /// The line as written (for the report).
    pub text: String,
    pub command: Command,
}

/// Parses a whole script; the error names the line.
pub fn parse(text: &str) -> Result<Vec<Line>, (usize, String)> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let command = parse_line(line).map_err(|m| (i + 1, m))?;
        out.push(Line {
            number: i + 1,
            text: line.to_string(),
            command,
        });
    }
    Ok(out)
}

fn parse_line(line: &str) -> Result<Command, String> {
    let mut words = line.split_whitespace();
    let name = words.next().unwrap_or("");
    let args: Vec<&str> = words.collect();
    let want = |n: usize| -> Result<(), String> {
        if args.len() == n {
            Ok(())
        } else {
            Err(format!(
                "`{name}` takes {n} argument(s), got {}",
                args.len()
            ))
        }
    };
    let num = |i: usize| -> Result<f32, String> {
        args[i]
            .parse::<f32>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("`{}` is not a finite number", args[i]))
    };
    let count = |i: usize| -> Result<u32, String> {
        args[i]
            .parse::<u32>()
            .map_err(|_| format!("`{}` is not a whole number", args[i]))
    };
    Ok(match name {
        "size" => {
            want(2)?;
            let (w, h) = (count(0)?, count(1)?);
            if w == 0 || h == 0 {
                return Err("size must be positive".into());
            }
            Command::Size(w, h)
        }
        "camera" => {
            want(3)?;
            let (az, el, d) = (num(0)?, num(1)?, num(2)?);
            if d <= 0.0 {
                return Err("camera distance must be positive".into());
            }
            Command::Camera(Orbit {
                azimuth_deg: az,
                elevation_deg: el,
                distance: d,
            })
        }
        "orbit" => {
            want(2)?;
            Command::Orbit(num(0)?, num(1)?)
        }
        "zoom" => {
            want(1)?;
            let f = num(0)?;
            if f <= 0.0 {
                return Err("zoom factor must be positive".into());
            }
            Command::Zoom(f)
        }
        "tf" => {
            want(1)?;
            Command::Tf(args[0].to_string())
        }
        "opacity" => {
            want(3)?;
            let (lo, hi, max) = (num(0)?, num(1)?, num(2)?);
            if hi < lo {
                return Err("opacity: HI is below LO".into());
            }
            if !(0.0..=1.0).contains(&max) {
                return Err("opacity: MAX must lie in 0..1".into());
            }
            Command::Opacity(lo, hi, max)
        }
        "alpha-thres" => {
            want(1)?;
            let a = num(0)?;
            if !(0.0..1.0).contains(&a) {
                return Err("alpha-thres must lie in [0, 1)".into());
            }
            Command::AlphaThres(a)
        }
        "method" => {
            want(1)?;
            Command::Method(match args[0] {
                "amr" => Method::Amr,
                "octree" => Method::Octree,
                "full" => Method::Full,
                m => return Err(format!("method `{m}`: expected amr, octree or full")),
            })
        }
        "blend" => {
            want(1)?;
            Command::Blend(match args[0] {
                "composite" => Blend::Composite,
                "mip" => Blend::Mip,
                "minip" => Blend::Minip,
                b => return Err(format!("blend `{b}`: expected composite, mip or minip")),
            })
        }
        "slices" => {
            want(1)?;
            let n = count(0)?;
            if n == 0 {
                return Err("slices must be at least 1".into());
            }
            Command::Slices(n)
        }
        "shade" => {
            want(1)?;
            Command::Shade(match args[0] {
                "on" => true,
                "off" => false,
                a => return Err(format!("shade `{a}`: expected on or off")),
            })
        }
        "wait" => {
            want(1)?;
            Command::Wait(count(0)?)
        }
        "screenshot" => {
            if args.is_empty() {
                return Err("`screenshot` takes a PATH".into());
            }
            // A path may contain spaces: everything after the command.
            Command::Screenshot(PathBuf::from(line["screenshot".len()..].trim()))
        }
        "quit" => {
            want(0)?;
            Command::Quit
        }
        other => return Err(format!("unknown command `{other}`")),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_every_command_and_skips_comments() {
        let s = "# a session\nsize 320 240\ncamera 30 20 1.6 # as --camera\norbit 5 -2\nzoom 0.9\n\
                 tf magma\nopacity 20 200 0.8\nalpha-thres 0.05\nmethod octree\nblend mip\nslices 300\n\
                 shade on\nwait 3\nscreenshot out dir/a b.png\n\nquit\n";
        let lines = parse(s).unwrap();
        let cmds: Vec<_> = lines.iter().map(|l| l.command.clone()).collect();
        assert_eq!(
            cmds,
            vec![
                Command::Size(320, 240),
                Command::Camera(Orbit {
                    azimuth_deg: 30.0,
                    elevation_deg: 20.0,
                    distance: 1.6
                }),
                Command::Orbit(5.0, -2.0),
                Command::Zoom(0.9),
                Command::Tf("magma".into()),
                Command::Opacity(20.0, 200.0, 0.8),
                Command::AlphaThres(0.05),
                Command::Method(Method::Octree),
                Command::Blend(Blend::Mip),
                Command::Slices(300),
                Command::Shade(true),
                Command::Wait(3),
                Command::Screenshot("out dir/a b.png".into()),
                Command::Quit,
            ]
        );
        assert_eq!(lines[0].number, 2);
        assert!(lines[4].command.is_edit() && !lines[3].command.is_edit());
    }

    #[test]
    fn errors_name_the_line() {
        for (s, line, needle) in [
            ("wait 1\nfly 3\n", 2, "unknown command"),
            ("size 0 10", 1, "positive"),
            ("camera 1 2", 1, "3 argument"),
            ("\n\nopacity 5 1 1", 3, "below"),
            ("method fast", 1, "amr, octree or full"),
            ("alpha-thres 1.5", 1, "[0, 1)"),
            ("zoom nan", 1, "finite"),
            ("wait -1", 1, "whole number"),
            ("shade yes", 1, "on or off"),
        ] {
            let (l, m) = parse(s).unwrap_err();
            assert_eq!(l, line, "{s}");
            assert!(m.contains(needle), "{s}: {m}");
        }
    }
}
