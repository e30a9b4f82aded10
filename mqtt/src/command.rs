//! Host commands to the alarm process: a DCMD acknowledge, shelve or unshelve becomes an
//! operator command over the alarm's request-response service, journalled there with the
//! operator's name.

use std::time::{Duration, Instant};

use iceoryx2::pending_response::PendingResponse;
use iceoryx2::prelude::ipc;
use springwatch_wire::alarm::{AlarmState, CommandReply, OPERATOR_COMMAND_VERSION, OperatorCommand, get_str, put_str};
use springwatch_wire::ipc::CommandClient;

use crate::session::HostCommand;

/// A request unanswered this long is sent again (the same id: applied once).
const RESEND_AFTER: Duration = Duration::from_millis(500);
/// … and given up after this long.
const GIVE_UP_AFTER: Duration = Duration::from_secs(5);

struct Pending {
    command: OperatorCommand,
    response: Option<PendingResponse<ipc::Service, OperatorCommand, (), CommandReply, ()>>,
    first: Instant,
    last: Instant,
}

pub struct CommandRelay {
    client: CommandClient,
    pending: Vec<Pending>,
    sent: u64,
    refused: u64,
    next_id: u64,
}

impl CommandRelay {
    pub fn new(client: CommandClient) -> CommandRelay {
        CommandRelay {
            client,
            pending: Vec::new(),
            sent: 0,
            refused: 0,
            // Distinct from every earlier run's ids (the alarm process keeps answered ids).
            next_id: crate::process::wall_ms() << 16,
        }
    }

    pub fn sent(&self) -> u64 {
        self.sent
    }

    pub fn refused(&self) -> u64 {
        self.refused
    }

    pub fn send(&mut self, c: HostCommand) {
        let HostCommand::Alarm {
            action,
            source,
            operator,
            duration_s,
            ..
        } = c
        else {
            return;
        };
        self.next_id += 1;
        let mut command = OperatorCommand {
            version: OPERATOR_COMMAND_VERSION,
            action: action.into(),
            source: [0; 32],
            operator: [0; 32],
            duration_s,
            issued_unix_ms: crate::process::wall_ms(),
            request_id: self.next_id,
            reason: [0; 64],
        };
        put_str(&mut command.source, &source);
        put_str(&mut command.operator, &operator);
        tracing::info!(%source, %operator, %action, duration_s, "operator action from a host: sent to the alarm process");
        self.sent += 1;
        let now = Instant::now();
        let response = self.client.send_copy(command).ok();
        self.pending.push(Pending {
            command,
            response,
            first: now,
            last: now,
        });
    }

    /// Takes the answers; resends what is unanswered; gives up on what stays so.
    pub fn poll(&mut self) {
        let mut i = 0;
        while i < self.pending.len() {
            if self.answered(i) {
                self.pending.swap_remove(i);
                continue;
            }
            let p = &mut self.pending[i];
            if p.first.elapsed() > GIVE_UP_AFTER {
                tracing::warn!(source = %get_str(&p.command.source), "operator action not answered by the alarm process: given up");
                self.refused += 1;
                self.pending.swap_remove(i);
                continue;
            }
            if p.last.elapsed() > RESEND_AFTER {
                p.response = self.client.send_copy(p.command).ok();
                p.last = Instant::now();
            }
            i += 1;
        }
    }

    fn answered(&mut self, i: usize) -> bool {
        let p = &self.pending[i];
        let Some(response) = &p.response else {
            return false;
        };
        while let Ok(Some(reply)) = response.receive() {
            if reply.version != OPERATOR_COMMAND_VERSION || reply.request_id != p.command.request_id {
                continue;
            }
            let source = get_str(&p.command.source);
            if reply.ok == 1 {
                let state = AlarmState::try_from(reply.state)
                    .map(|s| s.to_string())
                    .unwrap_or_else(|e| e.to_string());
                tracing::info!(%source, %state, "operator action done");
            } else {
                self.refused += 1;
                tracing::warn!(%source, reason = %get_str(&reply.message), "operator action refused by the alarm process");
            }
            return true;
        }
        false
    }
}
