//! `springwatch iox2-config`: the file it writes is the iceoryx2 configuration of the prefix, so
//! iceoryx2's own listing (`Node::list`, `Service::list` with the config loaded from the file:
//! what `iox2 node list` and `iox2 service list` do) finds the prefix's nodes and services, and
//! iceoryx2's defaults (no file) do not. A bad prefix or an unwritable file is refused, saying why.

mod common;

use std::process::Output;
use std::time::Duration;

use common::Run;
use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::prelude::*;
use springwatch_wire::ipc::{self as wire, ServiceNames};

const LIMIT: Duration = Duration::from_secs(30);

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn assert_refused(out: &Output, what: &str, says: &str) {
    let stderr = text(&out.stderr);
    assert!(
        !out.status.success(),
        "{what}: accepted; stdout:\n{}",
        text(&out.stdout)
    );
    assert!(stderr.contains(says), "{what}: stderr does not say `{says}`:\n{stderr}");
    assert!(!stderr.contains("panicked"), "{what}: panicked:\n{stderr}");
}

/// Whether iceoryx2 lists a live node with this id under `config`. The listing itself must work
/// (a root path that does not exist lists nothing), so "not found" is never a failed listing.
fn lists_node(config: &Config, id: &UniqueNodeId) -> bool {
    use iceoryx2::node::NodeView;
    let mut found = false;
    let listed = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Alive(view) = state
            && view.id() == id
        {
            found = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    listed.expect("iceoryx2 lists the nodes");
    found
}

/// Whether iceoryx2 lists a service of this name under `config`.
fn lists_service(config: &Config, name: &ServiceName) -> bool {
    let mut found = false;
    let listed = ipc::Service::list(config, |service| {
        if service.static_details.name() == name {
            found = true;
            return CallbackProgression::Stop;
        }
        CallbackProgression::Continue
    });
    listed.expect("iceoryx2 lists the services");
    found
}

#[test]
fn the_written_config_shows_iceoryx2_the_prefix_nodes_and_services_and_the_defaults_do_not() {
    let run = Run::new("iox2_config");
    // `--output` into a directory that does not exist yet, as `~/.config/iceoryx2/` on a fresh PC.
    let file = run.path("home/.config/iceoryx2/iceoryx2.toml");
    let file_arg = file.to_str().expect("utf-8 path");
    let written = run.output(
        "springwatch",
        &["iox2-config", "--prefix", &run.prefix, "--output", file_arg],
        LIMIT,
    );
    assert!(
        written.status.success(),
        "iox2-config --output: {}",
        text(&written.stderr)
    );
    let printed = run.output("springwatch", &["iox2-config", "--prefix", &run.prefix], LIMIT);
    assert!(printed.status.success(), "iox2-config: {}", text(&printed.stderr));
    let file_text = std::fs::read_to_string(&file).expect("config file written");
    assert_eq!(text(&printed.stdout), file_text, "standard output and --output differ");

    // Loaded by iceoryx2 itself, it is the Config the pipeline's processes build in code.
    let loaded =
        Config::from_file(&FilePath::new(file_arg.as_bytes()).expect("iceoryx2 file path")).expect("iceoryx2 loads it");
    let pipeline_config = run.settings.config().expect("pipeline config");
    assert_eq!(loaded, pipeline_config);
    assert_ne!(loaded, Config::default(), "the file must move iox2 off its defaults");
    assert_eq!(
        loaded.global.prefix.as_bytes(),
        format!("sw-{}.", run.prefix).as_bytes()
    );

    let node = run.settings.node("springwatch-iox2-config-test").expect("node");
    let frames_ready = ServiceNames::new(&format!("iox2cfg{}", std::process::id()))
        .frames_ready()
        .expect("service name");
    let service = wire::event(&node, &frames_ready).expect("service");

    assert!(
        lists_node(&loaded, node.id()),
        "the node is not listed with the written config"
    );
    assert!(
        lists_service(&loaded, &frames_ready),
        "the service is not listed with the written config"
    );
    let defaults = Config::default();
    assert!(
        !lists_node(&defaults, node.id()),
        "iceoryx2's defaults list the prefix's node"
    );
    assert!(
        !lists_service(&defaults, &frames_ready),
        "iceoryx2's defaults list the prefix's service"
    );

    drop(service);
    drop(node);
    run.finish();
}

#[test]
fn a_bad_prefix_or_an_unwritable_file_is_refused_naming_it() {
    let run = Run::new("iox2_config_bad");
    for prefix in ["plant.a", "plant/a", "", &"p".repeat(33)] {
        let out = run.output("springwatch", &["iox2-config", "--prefix", prefix], LIMIT);
        assert_refused(
            &out,
            &format!("prefix `{prefix}`"),
            &format!("invalid iceoryx2 prefix `{prefix}`"),
        );
        assert!(out.stdout.is_empty(), "prefix `{prefix}`: wrote a config");
    }

    // A directory cannot be made under a regular file, not even by root.
    let not_a_dir = run.path("not-a-directory");
    std::fs::write(&not_a_dir, "").expect("plain file");
    let unwritable = not_a_dir.join("iceoryx2.toml");
    let unwritable_arg = unwritable.to_str().expect("utf-8 path");
    let out = run.output(
        "springwatch",
        &["iox2-config", "--prefix", &run.prefix, "--output", unwritable_arg],
        LIMIT,
    );
    assert_refused(&out, "unwritable output", unwritable_arg);
    run.finish();
}
