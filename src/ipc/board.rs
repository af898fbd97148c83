//! The "latest pose" output (`ipc.pose_output = "latest"` or `"both"`): an iceoryx2
//! blackboard `<prefix>/poses/latest` with one entry (key 0) holding the newest
//! [`PoseMsg`]. The tracker is its only writer and updates the entry in place, which
//! allocates nothing; publish-subscribe in iceoryx2 0.10 boxes the shared state of every
//! loaned sample (one 48-byte allocation per pose). Readers copy the entry out; one that is
//! slower than the tracker sees only the newest pose, and the gap shows in `seq`.
//!
//! [`PoseSource`] hides which output a reader uses, so `houghlo poses` and the LiDAR
//! process's pacing work with either.

use iceoryx2::port::reader::{EntryHandle, Reader};
use iceoryx2::port::writer::{EntryHandleMut, Writer};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::blackboard::BlackboardCreateError;
use iceoryx2::service::port_factory::blackboard;

use super::channel::{Endpoints, PoseSubscriber};
use super::ipc_err;
use super::messages::PoseMsg;
use crate::Result;

/// The key of the one entry.
const KEY: u64 = 0;

type Board = blackboard::PortFactory<ipc::Service, u64>;

/// The board's name under the prefix, as text (for errors) and as a service name.
fn board_name(ep: &Endpoints) -> Result<(&str, ServiceName)> {
    let name = ep.names.pose_latest.as_str();
    let sname = ServiceName::new(name).map_err(|e| ipc_err(format!("service `{name}`"), e))?;
    Ok((name, sname))
}

/// The tracker's side. Field order is drop order: the entry before its writer before the
/// service.
pub struct PoseBoardWriter {
    entry: EntryHandleMut<ipc::Service, u64, PoseMsg>,
    _writer: Writer<ipc::Service, u64>,
    _board: Board,
}

impl PoseBoardWriter {
    /// Creates the blackboard (or opens one that readers of a previous tracker keep alive)
    /// and its writer. A second live tracker on the same prefix fails here: one writer.
    pub fn create(ep: &Endpoints) -> Result<PoseBoardWriter> {
        let (name, sname) = board_name(ep)?;
        let created = ep
            .node
            .service_builder(&sname)
            .blackboard_creator::<u64>()
            .max_readers(ep.max_pose_readers())
            .add::<PoseMsg>(KEY, PoseMsg::default())
            .create();
        let board = match created {
            Ok(b) => b,
            Err(BlackboardCreateError::AlreadyExists) => ep
                .node
                .service_builder(&sname)
                .blackboard_opener::<u64>()
                .open()
                .map_err(|e| ipc_err(format!("open blackboard `{name}`"), e))?,
            Err(e) => return Err(ipc_err(format!("create blackboard `{name}`"), e)),
        };
        let writer = board
            .writer_builder()
            .create()
            .map_err(|e| ipc_err(format!("create writer on `{name}` (another tracker?)"), e))?;
        let entry = writer
            .entry::<PoseMsg>(&KEY)
            .map_err(|e| ipc_err(format!("entry of `{name}`"), e))?;
        Ok(PoseBoardWriter {
            entry,
            _writer: writer,
            _board: board,
        })
    }

    /// Replaces the newest pose (a copy into shared memory; allocates nothing).
    pub fn update(&self, msg: PoseMsg) {
        self.entry.update_with_copy(msg);
    }
}

/// A reader's side of the board.
pub struct PoseBoardReader {
    entry: EntryHandle<ipc::Service, u64, PoseMsg>,
    _reader: Reader<ipc::Service, u64>,
    _board: Board,
}

impl PoseBoardReader {
    /// Opens the board; `None` while no tracker has created it yet.
    fn open(ep: &Endpoints) -> Result<Option<PoseBoardReader>> {
        let (name, sname) = board_name(ep)?;
        let board = match ep
            .node
            .service_builder(&sname)
            .blackboard_opener::<u64>()
            .open()
        {
            Ok(b) => b,
            Err(iceoryx2::service::builder::blackboard::BlackboardOpenError::DoesNotExist) => {
                return Ok(None);
            }
            Err(e) => return Err(ipc_err(format!("open blackboard `{name}`"), e)),
        };
        let reader = board
            .reader_builder()
            .create()
            .map_err(|e| ipc_err(format!("create reader on `{name}`"), e))?;
        let entry = reader
            .entry::<PoseMsg>(&KEY)
            .map_err(|e| ipc_err(format!("entry of `{name}`"), e))?;
        Ok(Some(PoseBoardReader {
            entry,
            _reader: reader,
            _board: board,
        }))
    }
}

/// Where a pose reader takes poses from, per `ipc.pose_output`: the stream when the
/// tracker publishes one, else the board.
pub enum PoseSource {
    /// The `<prefix>/poses` stream: every pose, queued per subscriber.
    Stream(PoseSubscriber),
    /// The `<prefix>/poses/latest` blackboard entry: the newest pose only.
    Latest {
        /// The blackboard's reader, `None` until the tracker has created the board.
        board: Option<PoseBoardReader>,
        /// `pose_sent_ns` of the last pose handed out (each pose has its own).
        last_sent_ns: u64,
    },
}

impl PoseSource {
    /// The source `ep`'s `ipc.pose_output` selects: the stream when the tracker publishes one, else
    /// the board.
    pub fn open(ep: &Endpoints) -> Result<PoseSource> {
        Ok(if ep.pose_output().stream() {
            PoseSource::Stream(ep.pose_subscriber()?)
        } else {
            PoseSource::Latest {
                board: PoseBoardReader::open(ep)?,
                last_sent_ns: 0,
            }
        })
    }

    /// Calls `f` on every pose that arrived since the last call (stream), or on the newest
    /// pose when it is new (board), until `f` returns false. Returns whether `f` asked to
    /// stop.
    pub fn drain(&mut self, ep: &Endpoints, mut f: impl FnMut(&PoseMsg) -> bool) -> Result<bool> {
        match self {
            PoseSource::Stream(sub) => loop {
                match sub.receive() {
                    Ok(Some(s)) => {
                        if !f(s.payload()) {
                            return Ok(true);
                        }
                    }
                    Ok(None) => return Ok(false),
                    Err(e) => return Err(ipc_err("receive pose", e)),
                }
            },
            PoseSource::Latest {
                board,
                last_sent_ns,
            } => {
                if board.is_none() {
                    *board = PoseBoardReader::open(ep)?;
                }
                let Some(b) = board else {
                    return Ok(false);
                };
                let p = *b.entry.get();
                if p.pose_sent_ns == 0 || p.pose_sent_ns == *last_sent_ns {
                    return Ok(false);
                }
                *last_sent_ns = p.pose_sent_ns;
                Ok(!f(&p))
            }
        }
    }
}
