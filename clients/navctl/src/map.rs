//! `navctl map get` and `navctl map put`: the map file as it lies on disk
//! (a shapes YAML, or a ROS map YAML beside its PGM image) and as it travels
//! ([`MapFile`], the image inline). navctl reads only the entries it needs
//! to send or write the file (`name:`, `image:`); navd parses and checks the
//! map, and its refusal names the field at fault.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use gracenav_proto::{MapData, MapFile, MapFormat, MapGet, MapName, MapVersion, Reply};
use serde::Deserialize;

use crate::args::Cli;
use crate::commands::answer;
use crate::errors::{BadInput, Request};
use crate::session::Client;

/// The least navctl waits for a map put's reply: navd builds the new
/// library before it answers.
const PUT_TIMEOUT: Duration = Duration::from_secs(120);

/// Print the map navd plans on; with `out`, write its file (and image).
pub async fn get(cli: &Cli, client: &Client, out: Option<&Path>) -> anyhow::Result<()> {
    let reply: Reply<MapData> = client.query(&client.keys.map_get(), &MapGet {}).await?;
    let data = answer(cli, Request::MapGet, reply)?;
    if !cli.json {
        print!("{}", describe(&data));
    }
    if let Some(out) = out {
        for written in write(&data.map, out)? {
            eprintln!("wrote {}", written.display());
        }
    }
    Ok(())
}

/// Send the map file at `path` to navd; print the version navd now plans on.
pub async fn put(cli: &Cli, client: &Client, path: &Path) -> anyhow::Result<()> {
    let file = read(path)?;
    let wait = cli.timeout.max(PUT_TIMEOUT);
    let reply: Reply<MapVersion> = client.query_within(&client.keys.map_put(), &file, wait).await?;
    let version = answer(cli, Request::MapPut, reply)?;
    if !cli.json {
        eprintln!("navd now plans on map {}", version.name);
        println!("{}", version.version);
    }
    Ok(())
}

/// `name`, `version` and `format`, one a line.
fn describe(data: &MapData) -> String {
    let format = match data.map.format {
        MapFormat::Shapes => "shapes",
        MapFormat::Ros => "ros",
    };
    format!(
        "name     {}\nversion  {}\nformat   {format}\n",
        data.map.name, data.version
    )
}

/// The entries of a map YAML navctl reads itself; every other key is
/// navd's to parse and check.
#[derive(Deserialize)]
struct Header {
    /// A shapes map's name; without it, a map is named after its file.
    name: Option<String>,
    /// A ROS map's image file; present exactly in a ROS map.
    image: Option<String>,
}

impl Header {
    /// The entries of the map YAML `text`.
    fn of(text: &str) -> Result<Header, serde_saphyr::Error> {
        serde_saphyr::from_str(text)
    }
}

/// The map file at `path` as it travels: a ROS map (the YAML has `image:`)
/// with its image read from that entry, relative to the YAML, else a shapes
/// map; named by a shapes map's `name:`, else by the file's stem, as navd
/// names its own map. Only what navctl cannot send is refused here (an
/// unreadable file or image, YAML that does not parse, a name that is no
/// map id); navd checks the map itself when it is put.
pub fn read(path: &Path) -> anyhow::Result<MapFile> {
    let fix = |why: String| {
        BadInput(format!(
            "{}: {why}\n  what to do: fix the map file, or the path to it or to its image",
            path.display()
        ))
    };
    let text = std::fs::read_to_string(path).map_err(|e| fix(format!("cannot read it: {e}")))?;
    let header = Header::of(&text).map_err(|e| fix(e.to_string()))?;
    let image = match &header.image {
        Some(entry) => {
            let image = path.parent().unwrap_or(Path::new("")).join(entry);
            let bytes = std::fs::read(&image)
                .map_err(|e| fix(format!("cannot read its image {}: {e}", image.display())))?;
            Some(bytes)
        }
        None => None,
    };
    let name = match (header.name, &image) {
        (Some(name), None) => name,
        _ => path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default(),
    };
    let name = MapName::new(&name).map_err(|e| {
        BadInput(format!(
            "{}: the map's name {name:?} is no valid map id ({e})\n  what to do: set `name:` in a shapes map, \
             or rename a ROS map's YAML file, to 1 to 64 of A-Z a-z 0-9 _ -",
            path.display(),
        ))
    })?;
    Ok(MapFile::new(name, text, image))
}

/// Write `map` to `out`, and a ROS map's image beside it; the paths written.
fn write(map: &MapFile, out: &Path) -> anyhow::Result<Vec<PathBuf>> {
    let cannot = |p: &Path| format!("cannot write {}: pick a writable --out path", p.display());
    std::fs::write(out, &map.text).with_context(|| cannot(out))?;
    let mut written = vec![out.to_owned()];
    if let Some(image) = &map.image {
        let path = image_path(out, &map.text)?;
        std::fs::write(&path, &image.0).with_context(|| cannot(&path))?;
        written.push(path);
    }
    Ok(written)
}

/// Where a ROS map's image goes: in `out`'s directory, under the file name
/// of the YAML's `image:` entry, so the pair loads as written. Only the
/// file name is kept, so a map from navd cannot write elsewhere.
fn image_path(out: &Path, yaml: &str) -> anyhow::Result<PathBuf> {
    let entry = Header::of(yaml)
        .ok()
        .and_then(|h| h.image)
        .context("navd's ROS map has no readable `image:` entry: a navd bug; see navd's log")?;
    let name = Path::new(&entry).file_name().with_context(|| {
        format!("navd's ROS map names its image {entry:?}, which has no file name: a navd bug")
    })?;
    if name != entry.as_str() {
        eprintln!(
            "navctl: the map's `image:` entry is {entry:?}; the image is written beside the YAML instead"
        );
    }
    Ok(out.parent().unwrap_or(Path::new("")).join(name))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn maps() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../maps")
    }

    #[test]
    fn shapes_and_ros_maps_are_read_as_they_travel() {
        let lab = read(&maps().join("lab.yaml")).unwrap();
        assert_eq!((lab.name.as_str(), lab.format), ("lab", MapFormat::Shapes));
        assert!(lab.image.is_none() && lab.text.contains("circle"));
        let ros = read(&maps().join("tb3_sandbox.yaml")).unwrap();
        assert_eq!((ros.name.as_str(), ros.format), ("tb3_sandbox", MapFormat::Ros));
        let pgm = std::fs::read(maps().join("tb3_sandbox.pgm")).unwrap();
        assert_eq!(ros.image.map(|i| i.0), Some(pgm));
    }

    #[test]
    fn a_map_file_navctl_cannot_send_says_what_to_fix() {
        let dir = std::env::temp_dir().join(format!("navctl-map-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (file, text, needle) in [
            ("bad.yaml", "bounds: {min: [0, 0], max: [-1, 2]\n", "bad.yaml"),
            ("lost.yaml", "image: lost.pgm\nresolution: 0.05\n", "lost.pgm"),
            (
                "no id.yaml",
                "bounds: {min: [0, 0], max: [1, 1]}\n",
                "no valid map id",
            ),
        ] {
            let path = dir.join(file);
            std::fs::write(&path, text).unwrap();
            let e = read(&path).unwrap_err();
            assert!(e.is::<BadInput>(), "{file}: {e:#}");
            let text = e.to_string();
            assert!(
                text.contains(needle) && text.contains("what to do"),
                "{file}: {text}"
            );
        }
        // What only navd's parser finds (bounds that enclose nothing) is
        // sent, for navd to refuse with the field at fault.
        let inside_out = dir.join("inside_out.yaml");
        std::fs::write(
            &inside_out,
            "name: flipped\nbounds: {min: [0, 0], max: [-1, 2]}\n",
        )
        .unwrap();
        let file = read(&inside_out).unwrap();
        assert_eq!((file.name.as_str(), file.format), ("flipped", MapFormat::Shapes));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_ros_image_lands_beside_the_yaml_under_its_own_name() {
        let out = Path::new("/tmp/maps/site.yaml");
        let yaml = "image: ../elsewhere/site.pgm\nresolution: 0.05\n";
        assert_eq!(image_path(out, yaml).unwrap(), Path::new("/tmp/maps/site.pgm"));
        assert!(image_path(out, "resolution: 0.05\n").is_err());
    }

    #[test]
    fn a_map_is_described_by_name_version_and_format() {
        let data = MapData {
            version: "9f2c".into(),
            map: read(&maps().join("lab.yaml")).unwrap(),
        };
        assert_eq!(describe(&data), "name     lab\nversion  9f2c\nformat   shapes\n");
    }
}
