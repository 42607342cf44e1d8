//! `navctl map get` and `navctl map put`: the map file as it lies on disk
//! (a shapes YAML, or a ROS map YAML beside its PGM image) and as it travels
//! ([`MapFile`], the image inline).

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use gracenav::map::Map;
use gracenav::service::state::travelling;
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

/// The bounds of navd's map, `[[x_min, y_min], [x_max, y_max]]` (m), for a
/// hint; `None` if navd will not say or its map does not parse here.
pub async fn bounds(client: &Client) -> Option<[[f64; 2]; 2]> {
    let reply: Reply<MapData> = client.query(&client.keys.map_get(), &MapGet {}).await.ok()?;
    let file = reply.into_result().ok()?.map;
    let map = match &file.image {
        Some(image) => Map::from_ros(file.name.as_str(), &file.text, &image.0),
        None => Map::from_shapes_yaml(file.name.as_str(), &file.text),
    };
    map.ok().map(|m| m.bounds())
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

/// The map file at `path` as it travels: checked here first with the core's
/// own parser (so a broken file is named before navd is asked), its ROS
/// image read from the YAML's `image:` entry, relative to the YAML.
pub fn read(path: &Path) -> anyhow::Result<MapFile> {
    let (map, source) = Map::load_with_source(path).map_err(|e| {
        BadInput(format!(
            "{e}\n  what to do: fix the map file: the message names the field at fault"
        ))
    })?;
    let name = MapName::new(map.name()).map_err(|e| {
        BadInput(format!(
            "{}: the map's name {:?} is no valid map id ({e})\n  what to do: set `name:` in a shapes map, \
             or rename a ROS map's YAML file, to 1 to 64 of A-Z a-z 0-9 _ -",
            path.display(),
            map.name()
        ))
    })?;
    Ok(travelling(name, source))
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
    /// The one key of a ROS map YAML this needs.
    #[derive(Deserialize)]
    struct ImageKey {
        image: String,
    }
    let entry = serde_saphyr::from_str::<ImageKey>(yaml)
        .context("navd's ROS map has no readable `image:` entry: a navd bug; see navd's log")?
        .image;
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
    fn a_broken_map_file_says_what_to_fix() {
        let dir = std::env::temp_dir().join(format!("navctl-map-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let bad = dir.join("bad.yaml");
        std::fs::write(&bad, "bounds: {min: [0, 0], max: [-1, 2]}\n").unwrap();
        let e = read(&bad).unwrap_err();
        assert!(e.is::<BadInput>(), "{e:#}");
        let text = e.to_string();
        assert!(
            text.contains("bad.yaml") && text.contains("fix the map file"),
            "{text}"
        );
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
