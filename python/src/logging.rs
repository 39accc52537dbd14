//! The library's `tracing` events forwarded to Python's `logging` (logger `gluemap`): INFO,
//! WARNING and ERROR records, so `logging.basicConfig(level=logging.INFO)` shows a run's
//! progress (each stage's start, counts and time). Events come from worker threads too; the
//! layer takes the GIL for each one, which is why every long call releases it.

use pyo3::prelude::*;
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::layer::{Context, Layer, SubscriberExt};

struct PythonLogging;

#[derive(Default)]
struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0.insert_str(0, &format!("{value:?}"));
        } else {
            self.0.push_str(&format!(" {}={value:?}", field.name()));
        }
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0.insert_str(0, value);
        } else {
            self.0.push_str(&format!(" {}={value}", field.name()));
        }
    }
}

impl<S: Subscriber> Layer<S> for PythonLogging {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let level = match *event.metadata().level() {
            Level::ERROR => 40,
            Level::WARN => 30,
            Level::INFO => 20,
            _ => return,
        };
        let mut message = Message::default();
        event.record(&mut message);
        Python::attach(|py| {
            let result = py
                .import("logging")
                .and_then(|logging| logging.call_method1("getLogger", ("gluemap",)))
                .and_then(|logger| logger.call_method1("log", (level, message.0.as_str())));
            if let Err(e) = result {
                e.print(py);
            }
        });
    }
}

/// Makes the forwarding layer the process's tracing subscriber (once; a host program that
/// installed its own keeps it).
pub fn install() {
    let _ = tracing::subscriber::set_global_default(tracing_subscriber::registry().with(PythonLogging));
}
