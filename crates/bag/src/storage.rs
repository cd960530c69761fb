//! The three bag containers, read as one stream of raw messages in recording order:
//! ROS 2's MCAP (the default since Iron; the `mcap` crate's sans-io linear reader, so the
//! file is read as it is decoded), ROS 2's SQLite `.db3` (rusqlite, SQLite built in) and
//! ROS 1's `.bag` (the `rosbag` crate, which maps the file and decompresses a chunk at a
//! time). A reader thread feeds a channel of [`READ_AHEAD`] messages: memory does not grow
//! with the bag's length, and decoding the container overlaps with whatever consumes it.

use crate::BagError;
use crate::wire::Encoding;
use std::collections::HashMap;
use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};

/// Messages decoded ahead of the consumer at most.
pub const READ_AHEAD: usize = 16;

/// Largest record or message accepted (a corrupt length must not allocate without bound):
/// far above a 4K RGB-D frame.
pub const MAX_RECORD_BYTES: usize = 256 << 20;

/// A bag's container format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Storage {
    /// ROS 2 MCAP (`.mcap`).
    Mcap,
    /// ROS 2 SQLite (`.db3`).
    Sqlite,
    /// ROS 1 (`.bag`).
    Ros1,
}

/// The files of one bag, in playing order.
#[derive(Debug, Clone, PartialEq)]
pub struct BagFiles {
    /// The container format.
    pub storage: Storage,
    /// Its files (a ROS 2 bag folder may split a recording over several).
    pub files: Vec<PathBuf>,
}

/// Whether `path` looks like a bag: a `.mcap`, `.db3` or `.bag` file, or a ROS 2 bag folder
/// (`metadata.yaml`).
pub fn recognise(path: &Path) -> bool {
    if path.is_dir() {
        path.join("metadata.yaml").is_file()
    } else {
        storage_of(path).is_some()
    }
}

fn storage_of(path: &Path) -> Option<Storage> {
    match path.extension()?.to_str()?.to_ascii_lowercase().as_str() {
        "mcap" => Some(Storage::Mcap),
        "db3" => Some(Storage::Sqlite),
        "bag" => Some(Storage::Ros1),
        _ => None,
    }
}

/// The files of the bag at `path`: the file itself, or the files a ROS 2 bag folder's
/// `metadata.yaml` lists under `relative_file_paths` (else its `.mcap` / `.db3` files by name).
pub fn locate(path: &Path) -> Result<BagFiles, BagError> {
    if !path.is_dir() {
        let storage = storage_of(path).ok_or_else(|| BagError::container(path, "not a bag: the name ends neither in .mcap, .db3 nor .bag"))?;
        if !path.is_file() {
            return Err(BagError::container(path, "no such file"));
        }
        return Ok(BagFiles { storage, files: vec![path.to_path_buf()] });
    }
    let meta = path.join("metadata.yaml");
    let mut files: Vec<PathBuf> = match std::fs::read_to_string(&meta) {
        Ok(text) => relative_file_paths(&text).into_iter().map(|f| path.join(f)).collect(),
        Err(_) => Vec::new(),
    };
    if files.is_empty() {
        let listing = std::fs::read_dir(path).map_err(|e| BagError::io(path, e))?;
        let mut found: Vec<PathBuf> = listing.filter_map(|e| e.ok().map(|e| e.path())).filter(|p| matches!(storage_of(p), Some(Storage::Mcap | Storage::Sqlite))).collect();
        found.sort();
        files = found;
    }
    let Some(first) = files.first() else {
        return Err(BagError::container(path, "a bag folder without .mcap or .db3 files (metadata.yaml lists none)"));
    };
    let storage = storage_of(first).ok_or_else(|| BagError::container(first, "metadata.yaml lists a file that is neither .mcap nor .db3"))?;
    for f in &files {
        if storage_of(f) != Some(storage) {
            return Err(BagError::container(f, "a bag folder mixes storage formats"));
        }
        if !f.is_file() {
            return Err(BagError::container(f, "listed in metadata.yaml but not found"));
        }
    }
    Ok(BagFiles { storage, files })
}

/// The list under `relative_file_paths:` of a rosbag2 `metadata.yaml` (its block form, as
/// rosbag2 and rosbags write it): enough YAML for this one field without a YAML parser.
fn relative_file_paths(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut inside: Option<usize> = None;
    for line in text.lines() {
        let indent = line.len() - line.trim_start().len();
        let t = line.trim();
        match inside {
            None if t == "relative_file_paths:" => inside = Some(indent),
            Some(base) if t.starts_with("- ") && indent >= base => out.push(t[2..].trim().trim_matches(['\'', '"']).to_string()),
            Some(_) if t.is_empty() => {}
            Some(_) => break,
            None => {}
        }
    }
    out
}

/// One topic of a bag.
#[derive(Debug, Clone, PartialEq)]
pub struct TopicInfo {
    /// Topic name.
    pub name: String,
    /// Message type without ROS 2's `/msg/`: `sensor_msgs/Image`.
    pub msg_type: String,
    /// How its messages are serialised.
    pub encoding: Encoding,
    /// Messages in the bag, where the container says.
    pub count: Option<u64>,
}

/// `sensor_msgs/msg/Image` and `sensor_msgs/Image` both as `sensor_msgs/Image`.
pub fn normalise_type(t: &str) -> String {
    t.replace("/msg/", "/")
}

fn encoding_of(name: &str, at: &Path) -> Result<Encoding, BagError> {
    match name {
        "cdr" => Ok(Encoding::Cdr),
        "ros1" => Ok(Encoding::Ros1),
        other => Err(BagError::container(at, format!("message encoding '{other}' (supported: cdr, ros1)"))),
    }
}

/// One message as stored.
#[derive(Debug, Clone)]
pub struct RawMessage {
    /// Index into the bag's topics.
    pub topic: usize,
    /// Index of the message among its topic's, from 0.
    pub index: u64,
    /// Recording time, nanoseconds.
    pub log_time_ns: u64,
    /// The serialised message.
    pub data: Vec<u8>,
}

/// Adds `t` to `topics` (by name; a name seen again keeps its first type) and returns its index.
fn intern(topics: &mut Vec<TopicInfo>, t: TopicInfo) -> Result<usize, BagError> {
    if let Some(i) = topics.iter().position(|x| x.name == t.name) {
        if topics[i].msg_type != t.msg_type {
            return Err(BagError::Topics(format!("topic {} carries both {} and {}", t.name, topics[i].msg_type, t.msg_type)));
        }
        if let (Some(a), Some(b)) = (topics[i].count, t.count) {
            topics[i].count = Some(a + b);
        }
        return Ok(i);
    }
    topics.push(t);
    Ok(topics.len() - 1)
}

/// The topics of a bag, over all its files.
pub fn topics(bag: &BagFiles) -> Result<Vec<TopicInfo>, BagError> {
    let mut out = Vec::new();
    for f in &bag.files {
        let found = match bag.storage {
            Storage::Mcap => mcap_topics(f)?,
            Storage::Sqlite => sqlite_topics(f)?,
            Storage::Ros1 => ros1_topics(f)?,
        };
        for t in found {
            intern(&mut out, t)?;
        }
    }
    Ok(out)
}

/// The bag's messages on the topics flagged in `wanted`, in recording order, read by a
/// thread [`READ_AHEAD`] messages ahead.
pub struct MessageStream {
    rx: Receiver<Result<RawMessage, BagError>>,
    /// Joined on drop (the thread ends when the channel closes).
    thread: Option<std::thread::JoinHandle<()>>,
}

impl MessageStream {
    /// Starts reading `bag`.
    pub fn open(bag: &BagFiles, topics: &[TopicInfo], wanted: &[bool]) -> Self {
        let (tx, rx) = sync_channel(READ_AHEAD);
        let (bag, topics, wanted) = (bag.clone(), topics.to_vec(), wanted.to_vec());
        let thread = std::thread::Builder::new()
            .name("motiongs-bag-reader".into())
            .spawn(move || {
                let mut counts = vec![0u64; topics.len()];
                let mut feed = Feed { tx: &tx, topics: &topics, wanted: &wanted, counts: &mut counts };
                for f in &bag.files {
                    let r = match bag.storage {
                        Storage::Mcap => read_mcap(f, &mut feed),
                        Storage::Sqlite => read_sqlite(f, &mut feed),
                        Storage::Ros1 => read_ros1(f, &mut feed),
                    };
                    match r {
                        Ok(Flow::Continue) => {}
                        Ok(Flow::Stop) => return,
                        Err(e) => {
                            // The consumer may have gone: then nobody needs the error.
                            if tx.send(Err(e)).is_err() {
                                tracing::debug!("bag reader: consumer gone before an error could be reported");
                            }
                            return;
                        }
                    }
                }
            })
            .expect("a thread can be spawned");
        Self { rx, thread: Some(thread) }
    }

    /// The next message, `None` at the end of the bag.
    pub fn next_message(&mut self) -> Option<Result<RawMessage, BagError>> {
        self.rx.recv().ok()
    }
}

impl Drop for MessageStream {
    fn drop(&mut self) {
        // Closing the receiver makes the thread's next send fail, and it returns.
        let (_, dummy) = sync_channel(0);
        drop(std::mem::replace(&mut self.rx, dummy));
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::warn!("the bag reader thread panicked");
        }
    }
}

/// Whether reading goes on.
enum Flow {
    Continue,
    Stop,
}

/// Where a reader thread sends what it reads.
struct Feed<'a> {
    tx: &'a SyncSender<Result<RawMessage, BagError>>,
    topics: &'a [TopicInfo],
    wanted: &'a [bool],
    counts: &'a mut [u64],
}

impl Feed<'_> {
    fn topic(&self, name: &str) -> Option<usize> {
        self.topics.iter().position(|t| t.name == name)
    }

    /// Sends one message of topic `topic` (when wanted); `Stop` when the consumer is gone.
    fn send(&mut self, topic: usize, log_time_ns: u64, data: &[u8]) -> Flow {
        let index = self.counts[topic];
        self.counts[topic] += 1;
        if !self.wanted[topic] {
            return Flow::Continue;
        }
        match self.tx.send(Ok(RawMessage { topic, index, log_time_ns, data: data.to_vec() })) {
            Ok(()) => Flow::Continue,
            Err(_) => Flow::Stop,
        }
    }
}

// ---- MCAP ----

/// Bytes of the end of an MCAP file: the footer record (opcode, length, summary start,
/// summary offset start, summary CRC) and the closing magic.
const MCAP_FOOTER_BYTES: u64 = 1 + 8 + 8 + 8 + 4 + 8;

/// Channels of an MCAP file: from its summary section when it has one, else from a pass over
/// the file (a recording cut short has no summary).
fn mcap_topics(path: &Path) -> Result<Vec<TopicInfo>, BagError> {
    let mut file = std::fs::File::open(path).map_err(|e| BagError::io(path, e))?;
    let len = file.metadata().map_err(|e| BagError::io(path, e))?.len();
    let mut summary = Vec::new();
    if len >= MCAP_FOOTER_BYTES + mcap::MAGIC.len() as u64 {
        let mut tail = [0u8; MCAP_FOOTER_BYTES as usize];
        file.seek(SeekFrom::Start(len - MCAP_FOOTER_BYTES)).map_err(|e| BagError::io(path, e))?;
        file.read_exact(&mut tail).map_err(|e| BagError::io(path, e))?;
        if &tail[29..] == mcap::MAGIC && tail[0] == 0x02 {
            let start = u64::from_le_bytes(tail[9..17].try_into().expect("8 bytes"));
            let end = len - MCAP_FOOTER_BYTES;
            if start > 0 && start < end && end - start <= MAX_RECORD_BYTES as u64 {
                file.seek(SeekFrom::Start(start)).map_err(|e| BagError::io(path, e))?;
                summary.resize((end - start) as usize, 0);
                file.read_exact(&mut summary).map_err(|e| BagError::io(path, e))?;
            }
        }
    }
    let mut tally = McapChannels::default();
    if summary.is_empty() {
        mcap_scan(path, |record| {
            tally.add(record);
            Ok(Flow::Continue)
        })?;
    } else {
        let mut rest = &summary[..];
        while rest.len() >= 9 {
            let op = rest[0];
            let n = u64::from_le_bytes(rest[1..9].try_into().expect("8 bytes"));
            let body = usize::try_from(n).ok().and_then(|n| rest.get(9..9 + n)).ok_or_else(|| BagError::container(path, "summary section: a record runs past its end"))?;
            let record = mcap::parse_record(op, body).map_err(|e| BagError::container(path, format!("summary section: {e}")))?;
            tally.add(&record);
            rest = &rest[9 + body.len()..];
        }
    }
    tally.topics(path)
}

/// Schemas, channels and message counts as MCAP records name them.
#[derive(Default)]
struct McapChannels {
    schemas: HashMap<u16, String>,
    channels: Vec<mcap::records::Channel>,
    counts: Option<std::collections::BTreeMap<u16, u64>>,
    messages: HashMap<u16, u64>,
}

impl McapChannels {
    fn add(&mut self, record: &mcap::records::Record<'_>) {
        use mcap::records::Record;
        match record {
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name.clone());
            }
            Record::Channel(c) if !self.channels.iter().any(|x| x.id == c.id) => self.channels.push(c.clone()),
            Record::Statistics(s) => self.counts = Some(s.channel_message_counts.clone()),
            Record::Message { header, .. } => *self.messages.entry(header.channel_id).or_default() += 1,
            _ => {}
        }
    }

    fn topics(self, path: &Path) -> Result<Vec<TopicInfo>, BagError> {
        let mut out = Vec::new();
        for c in &self.channels {
            let schema = self.schemas.get(&c.schema_id).ok_or_else(|| BagError::container(path, format!("channel {} names schema {}, which the file does not hold", c.topic, c.schema_id)))?;
            let count = match &self.counts {
                Some(counts) => Some(counts.get(&c.id).copied().unwrap_or(0)),
                None => Some(self.messages.get(&c.id).copied().unwrap_or(0)),
            };
            let t = TopicInfo { name: c.topic.clone(), msg_type: normalise_type(schema), encoding: encoding_of(&c.message_encoding, path)?, count };
            intern(&mut out, t)?;
        }
        Ok(out)
    }
}

/// Reads the MCAP file `path` from start to end, handing each record to `each`.
fn mcap_scan(path: &Path, mut each: impl FnMut(&mcap::records::Record<'_>) -> Result<Flow, BagError>) -> Result<Flow, BagError> {
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let mut file = std::fs::File::open(path).map_err(|e| BagError::io(path, e))?;
    let options = LinearReaderOptions::default().with_record_length_limit(MAX_RECORD_BYTES);
    let mut reader = LinearReader::new_with_options(options);
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| BagError::container(path, e.to_string()))? {
            LinearReadEvent::ReadRequest(n) => {
                let buf = reader.insert(n.min(MAX_RECORD_BYTES));
                let got = file.read(buf).map_err(|e| BagError::io(path, e))?;
                reader.notify_read(got);
            }
            LinearReadEvent::Record { data, opcode } => {
                let record = mcap::parse_record(opcode, data).map_err(|e| BagError::container(path, e.to_string()))?;
                if let Flow::Stop = each(&record)? {
                    return Ok(Flow::Stop);
                }
            }
        }
    }
    Ok(Flow::Continue)
}

fn read_mcap(path: &Path, feed: &mut Feed<'_>) -> Result<Flow, BagError> {
    // Channel ids are per file; topics are by name.
    let mut channel_topic: HashMap<u16, usize> = HashMap::new();
    mcap_scan(path, |record| {
        use mcap::records::Record;
        match record {
            Record::Channel(c) => {
                if let Some(t) = feed.topic(&c.topic) {
                    channel_topic.insert(c.id, t);
                }
                Ok(Flow::Continue)
            }
            Record::Message { header, data } => match channel_topic.get(&header.channel_id) {
                Some(&t) => Ok(feed.send(t, header.log_time, data)),
                None => Err(BagError::container(path, format!("a message on channel {} before that channel's record", header.channel_id))),
            },
            _ => Ok(Flow::Continue),
        }
    })
}

// ---- SQLite (rosbag2 .db3) ----

fn sqlite_open(path: &Path) -> Result<rusqlite::Connection, BagError> {
    let flags = rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX;
    rusqlite::Connection::open_with_flags(path, flags).map_err(|e| BagError::container(path, format!("SQLite: {e}")))
}

fn sql_err(path: &Path) -> impl Fn(rusqlite::Error) -> BagError + '_ {
    move |e| BagError::container(path, format!("SQLite: {e} (is this a rosbag2 .db3 bag?)"))
}

fn sqlite_topics(path: &Path) -> Result<Vec<TopicInfo>, BagError> {
    let db = sqlite_open(path)?;
    let mut counts: HashMap<i64, u64> = HashMap::new();
    let mut q = db.prepare("SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id").map_err(sql_err(path))?;
    let rows = q.query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, i64>(1)?))).map_err(sql_err(path))?;
    for row in rows {
        let (id, n) = row.map_err(sql_err(path))?;
        counts.insert(id, n.max(0) as u64);
    }
    let mut q = db.prepare("SELECT id, name, type, serialization_format FROM topics ORDER BY id").map_err(sql_err(path))?;
    let rows = q.query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, String>(1)?, r.get::<_, String>(2)?, r.get::<_, String>(3)?))).map_err(sql_err(path))?;
    let mut out = Vec::new();
    for row in rows {
        let (id, name, ty, format) = row.map_err(sql_err(path))?;
        let t = TopicInfo { name, msg_type: normalise_type(&ty), encoding: encoding_of(&format, path)?, count: Some(counts.get(&id).copied().unwrap_or(0)) };
        intern(&mut out, t)?;
    }
    Ok(out)
}

fn read_sqlite(path: &Path, feed: &mut Feed<'_>) -> Result<Flow, BagError> {
    let db = sqlite_open(path)?;
    let mut ids: HashMap<i64, usize> = HashMap::new();
    {
        let mut q = db.prepare("SELECT id, name FROM topics").map_err(sql_err(path))?;
        let rows = q.query_map([], |r| Ok((r.get::<_, i64>(0)?, r.get::<_, String>(1)?))).map_err(sql_err(path))?;
        for row in rows {
            let (id, name) = row.map_err(sql_err(path))?;
            if let Some(t) = feed.topic(&name) {
                ids.insert(id, t);
            }
        }
    }
    let mut q = db.prepare("SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp, id").map_err(sql_err(path))?;
    let mut rows = q.query([]).map_err(sql_err(path))?;
    while let Some(row) = rows.next().map_err(sql_err(path))? {
        let id: i64 = row.get(0).map_err(sql_err(path))?;
        let stamp: i64 = row.get(1).map_err(sql_err(path))?;
        let data = row.get_ref(2).map_err(sql_err(path))?.as_blob().map_err(|e| BagError::container(path, format!("SQLite: message data: {e}")))?;
        let &t = ids.get(&id).ok_or_else(|| BagError::container(path, format!("a message of topic id {id}, which the topics table does not hold")))?;
        if let Flow::Stop = feed.send(t, stamp.max(0) as u64, data) {
            return Ok(Flow::Stop);
        }
    }
    Ok(Flow::Continue)
}

// ---- ROS 1 ----

/// The `index_pos` of a ROS 1 bag's header record, checked to lie inside the file: the
/// `rosbag` crate slices the file at it unchecked (a truncated bag panicked there).
fn ros1_check_header(path: &Path) -> Result<(), BagError> {
    const MAGIC: &[u8] = b"#ROSBAG V2.0\n";
    let mut file = std::fs::File::open(path).map_err(|e| BagError::io(path, e))?;
    let len = file.metadata().map_err(|e| BagError::io(path, e))?.len();
    let mut head = vec![0u8; (len.min(4096)) as usize];
    file.read_exact(&mut head).map_err(|e| BagError::io(path, e))?;
    let bad = |m: &str| BagError::container(path, format!("ROS 1 bag: {m}"));
    if !head.starts_with(MAGIC) {
        return Err(bad("does not start with '#ROSBAG V2.0'"));
    }
    let rest = &head[MAGIC.len()..];
    let n = rest.get(..4).map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")) as usize).ok_or_else(|| bad("the header record is cut short"))?;
    let mut fields = rest.get(4..4 + n).ok_or_else(|| bad("the header record is cut short"))?;
    let mut index_pos = None;
    while fields.len() >= 4 {
        let m = u32::from_le_bytes(fields[..4].try_into().expect("4 bytes")) as usize;
        let field = fields.get(4..4 + m).ok_or_else(|| bad("a header field runs past the header"))?;
        if let Some(v) = field.strip_prefix(b"index_pos=") {
            index_pos = Some(u64::from_le_bytes(v.try_into().map_err(|_| bad("index_pos is not 8 bytes"))?));
        }
        fields = &fields[4 + m..];
    }
    match index_pos {
        Some(p) if p > 0 && p < len => Ok(()),
        Some(0) => Err(bad("index_pos is 0: the recording was not closed (reindex it with `rosbag reindex`)")),
        Some(p) => Err(bad(&format!("index_pos {p} lies beyond the file's {len} bytes (truncated?)"))),
        None => Err(bad("the header record has no index_pos")),
    }
}

/// Runs `f` on the `rosbag` crate and turns a panic of that crate (some corrupt files make it
/// index out of bounds) into an error naming the file.
fn ros1_guard<T>(path: &Path, f: impl FnOnce() -> Result<T, BagError>) -> Result<T, BagError> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).unwrap_or_else(|_| Err(BagError::container(path, "ROS 1 bag: corrupt (the reader stopped on an inconsistent record)")))
}

fn ros1_open(path: &Path) -> Result<rosbag::RosBag, BagError> {
    ros1_check_header(path)?;
    rosbag::RosBag::new(path).map_err(|e| BagError::container(path, format!("ROS 1 bag: {e}")))
}

fn ros1_err(path: &Path) -> impl Fn(rosbag::Error) -> BagError + '_ {
    move |e| BagError::container(path, format!("ROS 1 bag: {e}"))
}

fn ros1_topics(path: &Path) -> Result<Vec<TopicInfo>, BagError> {
    ros1_guard(path, || ros1_topics_unguarded(path))
}

fn ros1_topics_unguarded(path: &Path) -> Result<Vec<TopicInfo>, BagError> {
    let bag = ros1_open(path)?;
    let mut conns: Vec<(u32, String, String)> = Vec::new();
    let mut counts: HashMap<u32, u64> = HashMap::new();
    for record in bag.index_records() {
        match record.map_err(ros1_err(path))? {
            rosbag::IndexRecord::Connection(c) => conns.push((c.id, c.topic.to_string(), c.tp.to_string())),
            rosbag::IndexRecord::ChunkInfo(info) => {
                for e in info.entries() {
                    *counts.entry(e.conn_id).or_default() += e.count as u64;
                }
            }
            rosbag::IndexRecord::IndexData(_) => {}
        }
    }
    let mut out: Vec<TopicInfo> = Vec::new();
    for (id, name, ty) in conns {
        let count = counts.get(&id).copied().unwrap_or(0);
        intern(&mut out, TopicInfo { name, msg_type: normalise_type(&ty), encoding: Encoding::Ros1, count: Some(count) })?;
    }
    Ok(out)
}

fn read_ros1(path: &Path, feed: &mut Feed<'_>) -> Result<Flow, BagError> {
    ros1_guard(path, || read_ros1_unguarded(path, feed))
}

fn read_ros1_unguarded(path: &Path, feed: &mut Feed<'_>) -> Result<Flow, BagError> {
    let bag = ros1_open(path)?;
    let mut conn_topic: HashMap<u32, usize> = HashMap::new();
    for record in bag.chunk_records() {
        let rosbag::ChunkRecord::Chunk(chunk) = record.map_err(ros1_err(path))? else { continue };
        for msg in chunk.messages() {
            match msg.map_err(ros1_err(path))? {
                rosbag::MessageRecord::Connection(c) => {
                    if let Some(t) = feed.topic(c.topic) {
                        conn_topic.insert(c.id, t);
                    }
                }
                rosbag::MessageRecord::MessageData(m) => {
                    let &t = conn_topic.get(&m.conn_id).ok_or_else(|| BagError::container(path, format!("a message on connection {} before that connection's record", m.conn_id)))?;
                    if let Flow::Stop = feed.send(t, m.time, m.data) {
                        return Ok(Flow::Stop);
                    }
                }
            }
        }
    }
    Ok(Flow::Continue)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_file_list_of_a_metadata_yaml() {
        let text = "rosbag2_bagfile_information:\n  relative_file_paths:\n  - a_0.mcap\n  - 'a_1.mcap'\n  starting_time:\n    nanoseconds_since_epoch: 1\n";
        assert_eq!(relative_file_paths(text), vec!["a_0.mcap", "a_1.mcap"]);
        assert!(relative_file_paths("version: 9\n").is_empty());
    }

    #[test]
    fn types_lose_the_ros2_msg_namespace() {
        assert_eq!(normalise_type("sensor_msgs/msg/Image"), "sensor_msgs/Image");
        assert_eq!(normalise_type("tf/tfMessage"), "tf/tfMessage");
    }
}
