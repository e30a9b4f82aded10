//! `springwatch plant-view`: the plant as a whole. A Sparkplug host application on the plant's
//! broker (`spBv1.0/<group>/#`) that follows every edge PC and screen, and serves the HMI's
//! plant page: each screen's worst alarm, commissioned state and last data time, stale nodes
//! with the time they went stale, and the operator's acknowledge sent to the right screen.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use anyhow::Context;

use crate::pipeline::PipelineConfig;

#[derive(Debug, clap::Args)]
pub struct PlantViewArgs {
    /// The plant's broker, its group, login and TLS (else `[mqtt]` of --config).
    #[command(flatten)]
    pub mqtt: crate::daemons::MqttOptions,
    /// Pipeline settings: `[mqtt]` for the broker, `[hmi]` for the page (bind, users, login).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Serve the plant page here (overrides `[hmi] bind`).
    #[arg(long, value_name = "ADDR:PORT")]
    pub hmi: Option<String>,
    /// The users who may acknowledge (overrides `[hmi] users_file`).
    #[arg(long)]
    pub users: Option<PathBuf>,
    /// Announce this view as the Sparkplug primary host with this id (`spBv1.0/STATE/<id>`).
    #[arg(long)]
    pub primary_host_id: Option<String>,
    /// A node whose data stopped this long ago is shown stale, s (edges send every value at
    /// least every `[mqtt] max_interval_s`, 10 s; a dead link shows sooner, by its NDEATH).
    #[arg(long, default_value_t = 15.0)]
    pub stale_after_s: f64,
}

pub fn run(args: &PlantViewArgs) -> anyhow::Result<()> {
    let shutdown = crate::proc::shutdown_flag()?;
    let pipeline = PipelineConfig::load_or_default(args.config.as_deref())?;
    let mqtt = args.mqtt.apply(pipeline.mqtt);
    let mut hmi = pipeline.hmi;
    if let Some(b) = &args.hmi {
        hmi.bind = b.clone();
    }
    if let Some(u) = &args.users {
        hmi.users_file = Some(u.clone());
    }
    let mut checker = springwatch_model::config::Checker::new();
    mqtt.check("mqtt", &mut checker);
    hmi.check("hmi", &mut checker);
    checker.within("--stale-after-s", args.stale_after_s, 1.0, 3600.0, "s");
    checker.finish("the plant view's options and settings")?;
    springwatch_mqtt::topic::check_id("group", &mqtt.group)?;
    if let Some(h) = &args.primary_host_id {
        springwatch_mqtt::topic::check_id("primary host id", h)?;
    }
    let (broker, password) = crate::daemons::broker_login(&mqtt)?;
    let broker_text = format!("{}:{}", broker.host, broker.port);
    let tls = if broker.tls {
        Some(springwatch_mqtt::link::tls_config(mqtt.ca_file.as_deref()).map_err(anyhow::Error::msg)?)
    } else {
        None
    };
    let host_cfg = springwatch_mqtt::plant_view::PlantViewConfig {
        link: springwatch_mqtt::link::LinkSettings {
            broker,
            client_id: format!("springwatch-plant-view-{}", std::process::id()),
            credentials: mqtt.user.clone().zip(password),
            tls,
            keep_alive: Duration::from_secs_f64(mqtt.keep_alive_s),
        },
        group: mqtt.group.clone(),
        host_id: args.primary_host_id.clone(),
        stale_after: Duration::from_secs_f64(args.stale_after_s),
    };
    let page = springwatch_hmi::plant::PlantHmiConfig {
        bind: hmi.bind.parse().context("bind address")?,
        users: hmi.users_file.clone(),
        read_requires_login: hmi.read_requires_login,
        session_ttl: Duration::from_secs_f64(hmi.session_ttl_s),
    };
    let (view, acks_in, acks_out) = springwatch_mqtt::plant_view::shared();
    let host = {
        let (view, shutdown) = (Arc::clone(&view), Arc::clone(&shutdown));
        std::thread::Builder::new()
            .name("plant-host".into())
            .spawn(move || springwatch_mqtt::plant_view::run(&host_cfg, &view, &acks_out, &shutdown))
            .context("starting the host thread")?
    };
    println!(
        "springwatch plant-view: group {} on {broker_text}, page at http://{}/",
        mqtt.group, hmi.bind
    );
    let served = springwatch_hmi::plant::serve(&page, view, acks_in, Arc::clone(&shutdown));
    shutdown.store(true, Ordering::Relaxed);
    let _ = host.join();
    served?;
    Ok(())
}
