//! A user-space CAN bus across processes: vcan's semantics (every frame a member sends is
//! received by every *other* member, in one total order) over one shared-memory file,
//! `/dev/shm/vservo-canbus-<name>`, for machines without SocketCAN.
//!
//! Layout: a header (magic, ring length, `head` claim counter, a 32-bit futex word, the
//! member table) and a ring of [`RING_SLOTS`] slots, each a sequence word plus three data
//! words. A sender claims sequence `s` with `fetch_add` on `head`, marks slot `s % N` busy,
//! writes the frame and publishes `s + 1` in the slot's sequence word (a seqlock, so a reader
//! lapped while copying notices); then it bumps the futex word and wakes the waiters. Each
//! member keeps its own read index, so sending never waits for a reader; a reader that falls
//! a whole ring behind loses the overwritten frames and counts them ([`ShmBusMember::dropped`]),
//! like a full socket queue. A sender that dies between claim and publish costs the readers
//! [`STALLED_SLOT_GRACE`], then the slot is skipped ([`ShmBusMember::skipped`]).
//!
//! Life cycle: the first `open` creates and initialises the file (under `flock`); members
//! register their pid in the header's member table. The last member to leave removes the
//! file. Members of crashed processes are purged by pid at every join and leave, so a stale
//! file (everyone crashed) is safely reused: new members start at the current head and the
//! file is removed again when the last live member leaves. The file is created with mode
//! 0600: every member must run as the same user.
//!
//! Known limit: a sender stalled mid-write for a whole ring of other frames (4096) could
//! tear one frame; on a 100 Hz bus that is a stall of many seconds.

use std::fs::{File, OpenOptions};
use std::os::fd::AsRawFd;
use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering, fence};
use std::time::{Duration, Instant};

use crate::{BusError, CanError, CanFrame, CanId, CanTransport, MAX_DLC};

/// Frames in the ring: how far a reader may fall behind before frames are dropped for it.
pub const RING_SLOTS: u64 = 4096;
/// Members a bus can have at once (entries of the header's member table).
pub const MAX_MEMBERS: usize = 64;
/// How long a reader waits for a claimed but unpublished slot before skipping it (the
/// sender died or is descheduled; a live sender takes well under a microsecond).
pub const STALLED_SLOT_GRACE: Duration = Duration::from_millis(20);
/// Directory of the bus files (a tmpfs on Linux).
pub const SHM_DIRECTORY: &str = "/dev/shm";

const MAGIC: u64 = 0x7673_6572_766f_4342; // "vservoCB"
const BUSY: u64 = 1 << 63;
const FUTEX_WAIT: libc::c_int = 0;
const FUTEX_WAKE: libc::c_int = 1;

const KIND_DATA: u64 = 1;
const KIND_REMOTE: u64 = 2;
const KIND_ERROR: u64 = 3;
const EXTENDED_FLAG: u64 = 1 << 32;

#[repr(C)]
struct Header {
    magic: AtomicU64,
    slots: AtomicU64,
    /// Next sequence to claim (total order of the bus).
    head: AtomicU64,
    /// Bumped after every publish; readers sleep on it.
    futex: AtomicU32,
    /// Readers inside `FUTEX_WAIT` (senders skip the wake syscall when zero).
    waiters: AtomicU32,
    next_member_id: AtomicU32,
    _reserved: AtomicU32,
    /// Pid of each member (0 = free), changed only under the file lock.
    members: [AtomicU32; MAX_MEMBERS],
}

#[repr(C)]
struct Slot {
    /// `s + 1` once sequence `s` is published here; `BUSY | (s + 1)` while it is written.
    sequence: AtomicU64,
    /// Sender id (low 32 bits), kind (bits 32..40), dlc (bits 40..48).
    meta: AtomicU64,
    /// Identifier (low 32 bits) and the extended flag, or the error-class bits.
    id: AtomicU64,
    data: AtomicU64,
}

const fn mapping_len() -> usize {
    size_of::<Header>() + RING_SLOTS as usize * size_of::<Slot>()
}

/// The mapped file; unmapped on drop.
struct Mapping {
    base: *mut u8,
}

// SAFETY: the mapping is only accessed through atomics, from any thread.
unsafe impl Send for Mapping {}

impl Mapping {
    fn new(file: &File, path: &Path) -> Result<Self, CanError> {
        // SAFETY: mapping a file we hold open, with the length it was checked to have.
        let base = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                mapping_len(),
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                file.as_raw_fd(),
                0,
            )
        };
        if base == libc::MAP_FAILED {
            return Err(shm_error(path, std::io::Error::last_os_error()));
        }
        Ok(Self { base: base.cast() })
    }

    fn header(&self) -> &Header {
        // SAFETY: the mapping starts with a header, page-aligned; all fields are atomics
        // (zero is a valid bit pattern for each).
        unsafe { &*self.base.cast::<Header>() }
    }

    fn slot(&self, sequence: u64) -> &Slot {
        let index = (sequence % RING_SLOTS) as usize;
        // SAFETY: index < RING_SLOTS, so the slot lies inside the mapping, after the header
        // (whose size is a multiple of 8, the slots' alignment).
        unsafe { &*self.base.add(size_of::<Header>()).cast::<Slot>().add(index) }
    }
}

impl Drop for Mapping {
    fn drop(&mut self) {
        // SAFETY: unmapping exactly what `new` mapped; no reference outlives `self`.
        unsafe { libc::munmap(self.base.cast(), mapping_len()) };
    }
}

fn shm_error(path: &Path, source: std::io::Error) -> CanError {
    CanError::SharedMemory {
        path: path.to_owned(),
        source,
    }
}

/// Holds `flock(LOCK_EX)` on the bus file until dropped.
struct FileLock<'a>(&'a File);

impl<'a> FileLock<'a> {
    fn lock(file: &'a File, path: &Path) -> Result<Self, CanError> {
        loop {
            // SAFETY: flock on an open descriptor.
            if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX) } == 0 {
                return Ok(Self(file));
            }
            let error = std::io::Error::last_os_error();
            if error.kind() != std::io::ErrorKind::Interrupted {
                return Err(shm_error(path, error));
            }
        }
    }
}

impl Drop for FileLock<'_> {
    fn drop(&mut self) {
        // SAFETY: unlocking the descriptor locked in `lock`.
        unsafe { libc::flock(self.0.as_raw_fd(), libc::LOCK_UN) };
    }
}

fn process_alive(pid: u32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return false;
    };
    // SAFETY: signal 0 only checks that the process exists.
    let result = unsafe { libc::kill(pid, 0) };
    result == 0 || std::io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH)
}

/// Frees the member entries of processes that no longer exist (under the file lock).
fn purge_dead_members(header: &Header) {
    for entry in &header.members {
        let pid = entry.load(Ordering::Relaxed);
        if pid != 0 && !process_alive(pid) {
            entry.store(0, Ordering::Relaxed);
        }
    }
}

/// The path of the bus file for `name`.
pub fn bus_path(name: &str) -> PathBuf {
    Path::new(SHM_DIRECTORY).join(format!("vservo-canbus-{name}"))
}

fn check_name(name: &str) -> Result<(), CanError> {
    let valid = !name.is_empty()
        && name.len() <= 200
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b))
        && !name.starts_with('.');
    if valid {
        Ok(())
    } else {
        Err(CanError::InvalidBusName {
            name: name.to_owned(),
        })
    }
}

/// A member of the shared-memory bus named at [`open`](Self::open): a [`CanTransport`]
/// endpoint. Sees the frames sent after it joined.
pub struct ShmBusMember {
    mapping: Mapping,
    file: File,
    path: PathBuf,
    name: String,
    id: u32,
    entry: usize,
    next: u64,
    dropped: u64,
    skipped: u64,
    /// When the reader first found its next slot claimed but unpublished.
    stalled_since: Option<Instant>,
}

impl std::fmt::Debug for ShmBusMember {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ShmBusMember")
            .field("name", &self.name)
            .field("id", &self.id)
            .field("next", &self.next)
            .finish()
    }
}

impl ShmBusMember {
    /// Joins the bus `name` (letters, digits, `-`, `_`, `.`), creating its file on first use.
    pub fn open(name: &str) -> Result<Self, CanError> {
        check_name(name)?;
        let path = bus_path(name);
        // A leaving member may unlink the file between our open and our lock: retry on the
        // new file until the locked file is the one at the path.
        loop {
            let file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .mode(0o600)
                .open(&path)
                .map_err(|source| shm_error(&path, source))?;
            let lock = FileLock::lock(&file, &path)?;
            let opened = file.metadata().map_err(|source| shm_error(&path, source))?;
            match std::fs::metadata(&path) {
                Ok(current) if current.ino() == opened.ino() && current.dev() == opened.dev() => {}
                Ok(_) => continue,
                Err(error) if error.kind() == std::io::ErrorKind::NotFound => continue,
                Err(error) => return Err(shm_error(&path, error)),
            }
            let fresh = opened.len() == 0;
            if fresh {
                file.set_len(mapping_len() as u64)
                    .map_err(|source| shm_error(&path, source))?;
            } else if opened.len() != mapping_len() as u64 {
                return Err(CanError::IncompatibleBus { path });
            }
            let mapping = Mapping::new(&file, &path)?;
            let header = mapping.header();
            match header.magic.load(Ordering::Acquire) {
                // Created, or its creator died before finishing: initialise (we hold the lock).
                0 => {
                    header.slots.store(RING_SLOTS, Ordering::Relaxed);
                    header.magic.store(MAGIC, Ordering::Release);
                }
                MAGIC if header.slots.load(Ordering::Relaxed) == RING_SLOTS => {}
                _ => return Err(CanError::IncompatibleBus { path }),
            }
            purge_dead_members(header);
            let Some(entry) = header
                .members
                .iter()
                .position(|m| m.load(Ordering::Relaxed) == 0)
            else {
                return Err(CanError::BusFull {
                    name: name.to_owned(),
                });
            };
            header.members[entry].store(std::process::id(), Ordering::Relaxed);
            let id = header.next_member_id.fetch_add(1, Ordering::Relaxed);
            let next = header.head.load(Ordering::SeqCst);
            drop(lock);
            return Ok(Self {
                mapping,
                file,
                path,
                name: name.to_owned(),
                id,
                entry,
                next,
                dropped: 0,
                skipped: 0,
                stalled_since: None,
            });
        }
    }

    /// The bus name given to [`open`](Self::open).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The bus file (`/dev/shm/vservo-canbus-<name>`).
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Frames lost to this member because it fell a whole ring behind.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Slots skipped because their sender did not publish within [`STALLED_SLOT_GRACE`].
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// Members registered in the header (entries of dead processes count until the next
    /// join or leave purges them), for diagnostics and tests.
    pub fn members(&self) -> usize {
        self.mapping
            .header()
            .members
            .iter()
            .filter(|m| m.load(Ordering::Relaxed) != 0)
            .count()
    }

    /// The next frame of another member if one is published, advancing the read index
    /// past own frames, lapped and abandoned slots. `Err(())` = the slot is pending.
    fn poll(&mut self) -> Result<Option<CanFrame>, ()> {
        loop {
            let header = self.mapping.header();
            let head = header.head.load(Ordering::SeqCst);
            if head.saturating_sub(self.next) > RING_SLOTS {
                let oldest = head - RING_SLOTS;
                self.dropped += oldest - self.next;
                self.next = oldest;
                self.stalled_since = None;
            }
            if self.next >= head {
                return Ok(None);
            }
            let slot = self.mapping.slot(self.next);
            let expected = self.next + 1;
            let sequence = slot.sequence.load(Ordering::Acquire);
            if sequence == expected {
                let meta = slot.meta.load(Ordering::Relaxed);
                let id = slot.id.load(Ordering::Relaxed);
                let data = slot.data.load(Ordering::Relaxed);
                fence(Ordering::Acquire);
                if slot.sequence.load(Ordering::Relaxed) != expected {
                    continue; // overwritten while copying: lapped, recount from the head
                }
                self.next += 1;
                self.stalled_since = None;
                if meta as u32 == self.id {
                    continue;
                }
                match decode(meta, id, data) {
                    Some(frame) => return Ok(Some(frame)),
                    None => continue,
                }
            }
            if sequence & !BUSY > expected {
                // A later lap claimed the slot, so the head has moved past it: the head
                // check above counts what was lost.
                continue;
            }
            // Claimed but not yet published.
            let since = *self.stalled_since.get_or_insert_with(Instant::now);
            if since.elapsed() >= STALLED_SLOT_GRACE {
                self.next += 1;
                self.skipped += 1;
                self.stalled_since = None;
                continue;
            }
            return Err(());
        }
    }
}

fn encode(sender: u32, frame: &CanFrame) -> (u64, u64, u64) {
    let id_word =
        |id: CanId| u64::from(id.raw()) | if id.is_extended() { EXTENDED_FLAG } else { 0 };
    let meta = |kind: u64, dlc: u8| u64::from(sender) | kind << 32 | u64::from(dlc) << 40;
    match frame {
        CanFrame::Data { id, dlc, data } => (
            meta(KIND_DATA, *dlc),
            id_word(*id),
            u64::from_le_bytes(*data),
        ),
        CanFrame::Remote { id, dlc } => (meta(KIND_REMOTE, *dlc), id_word(*id), 0),
        CanFrame::Error(error) => (
            meta(KIND_ERROR, MAX_DLC as u8),
            u64::from(error.class_bits()),
            u64::from_le_bytes(*error.detail()),
        ),
    }
}

/// Decodes a slot; `None` for anything a well-behaved sender cannot have written.
fn decode(meta: u64, id: u64, data: u64) -> Option<CanFrame> {
    let kind = (meta >> 32) & 0xff;
    let dlc = ((meta >> 40) & 0xff) as u8;
    let can_id = || {
        let raw = id as u32;
        if id & EXTENDED_FLAG != 0 {
            CanId::extended(raw).ok()
        } else {
            u16::try_from(raw)
                .ok()
                .and_then(|raw| CanId::standard(raw).ok())
        }
    };
    if usize::from(dlc) > MAX_DLC {
        return None;
    }
    match kind {
        KIND_DATA => {
            let mut bytes = data.to_le_bytes();
            bytes[usize::from(dlc)..].fill(0);
            Some(CanFrame::Data {
                id: can_id()?,
                dlc,
                data: bytes,
            })
        }
        KIND_REMOTE => Some(CanFrame::Remote { id: can_id()?, dlc }),
        KIND_ERROR => Some(CanFrame::Error(BusError::from_raw(
            id as u32,
            data.to_le_bytes(),
        ))),
        _ => None,
    }
}

fn futex_wait(word: &AtomicU32, expected: u32, timeout: Duration) {
    let timeout = libc::timespec {
        tv_sec: libc::time_t::try_from(timeout.as_secs()).unwrap_or(libc::time_t::MAX),
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    // SAFETY: FUTEX_WAIT (shared, not private: the word is in a MAP_SHARED mapping) on a
    // live 32-bit atomic with a relative time-out; EINTR, EAGAIN and ETIMEDOUT all just
    // return to the caller's loop.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            FUTEX_WAIT,
            expected,
            &timeout as *const libc::timespec,
            std::ptr::null::<u32>(),
            0u32,
        );
    }
}

fn futex_wake_all(word: &AtomicU32) {
    // SAFETY: FUTEX_WAKE on a live 32-bit atomic; wakes every waiter.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            FUTEX_WAKE,
            libc::c_int::MAX,
            std::ptr::null::<libc::timespec>(),
            std::ptr::null::<u32>(),
            0u32,
        );
    }
}

impl CanTransport for ShmBusMember {
    fn send(&mut self, frame: &CanFrame) -> Result<(), CanError> {
        let header = self.mapping.header();
        let sequence = header.head.fetch_add(1, Ordering::SeqCst);
        let slot = self.mapping.slot(sequence);
        let (meta, id, data) = encode(self.id, frame);
        let busy = BUSY | (sequence + 1);
        slot.sequence.store(busy, Ordering::Relaxed);
        fence(Ordering::Release);
        slot.meta.store(meta, Ordering::Relaxed);
        slot.id.store(id, Ordering::Relaxed);
        slot.data.store(data, Ordering::Relaxed);
        // Fails only if a sender of a later lap took the slot meanwhile: the frame is lost
        // for everyone, like a frame that lost arbitration forever.
        let _ = slot.sequence.compare_exchange(
            busy,
            sequence + 1,
            Ordering::Release,
            Ordering::Relaxed,
        );
        header.futex.fetch_add(1, Ordering::SeqCst);
        if header.waiters.load(Ordering::SeqCst) > 0 {
            futex_wake_all(&header.futex);
        }
        Ok(())
    }

    fn receive(&mut self, timeout: Duration) -> Result<Option<CanFrame>, CanError> {
        let deadline = Instant::now() + timeout;
        loop {
            // Read the futex word before looking, so a publish in between makes the wait
            // return at once instead of being missed.
            let observed = self.mapping.header().futex.load(Ordering::SeqCst);
            let pending = match self.poll() {
                Ok(Some(frame)) => return Ok(Some(frame)),
                Ok(None) => false,
                Err(()) => true,
            };
            let remaining = deadline.saturating_duration_since(Instant::now());
            if remaining.is_zero() {
                return Ok(None);
            }
            let wait = if pending {
                remaining.min(STALLED_SLOT_GRACE / 4)
            } else {
                remaining
            };
            let header = self.mapping.header();
            header.waiters.fetch_add(1, Ordering::SeqCst);
            futex_wait(&header.futex, observed, wait);
            header.waiters.fetch_sub(1, Ordering::SeqCst);
        }
    }
}

impl Drop for ShmBusMember {
    fn drop(&mut self) {
        let Ok(_lock) = FileLock::lock(&self.file, &self.path) else {
            return;
        };
        let header = self.mapping.header();
        header.members[self.entry].store(0, Ordering::Relaxed);
        purge_dead_members(header);
        if header
            .members
            .iter()
            .all(|m| m.load(Ordering::Relaxed) == 0)
        {
            // Under the lock; a concurrent opener re-checks the path after locking.
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_frame_kind_survives_encoding() {
        let frames = [
            CanFrame::data(CanId::Standard(0x7ff), &[1, 2, 3]).unwrap(),
            CanFrame::data(CanId::Extended(0x1fff_ffff), &[9; 8]).unwrap(),
            CanFrame::remote(CanId::Standard(0x123), 4).unwrap(),
            CanFrame::Error(BusError::from_raw(0x204, [0, 4, 0, 0, 0, 0, 97, 128])),
        ];
        for frame in frames {
            let (meta, id, data) = encode(7, &frame);
            assert_eq!(meta as u32, 7);
            assert_eq!(decode(meta, id, data), Some(frame));
        }
    }

    #[test]
    fn garbage_slots_decode_to_nothing_or_valid_frames() {
        assert_eq!(decode(0, 0, 0), None, "unknown kind");
        assert_eq!(decode(KIND_DATA << 32 | 9 << 40, 1, 0), None, "dlc 9");
        assert_eq!(decode(KIND_DATA << 32, 0x800, 0), None, "11-bit overflow");
        let frame = decode(KIND_DATA << 32 | 2 << 40, 0x12, u64::MAX).unwrap();
        assert_eq!(
            frame.payload(),
            &[0xff, 0xff],
            "bytes past the dlc are zeroed"
        );
    }

    /// A sender that dies between claim and publish (here: a claim with no write) costs the
    /// readers the grace period once; the frames after it still arrive, in order.
    #[test]
    fn an_abandoned_slot_is_skipped_after_the_grace() {
        let name = format!("unit-{}-abandoned", std::process::id());
        let mut sender = ShmBusMember::open(&name).unwrap();
        let mut reader = ShmBusMember::open(&name).unwrap();
        sender.mapping.header().head.fetch_add(1, Ordering::SeqCst);
        let frame = CanFrame::data(CanId::Standard(0x181), &[5]).unwrap();
        sender.send(&frame).unwrap();
        let start = Instant::now();
        assert_eq!(reader.receive(Duration::from_secs(2)).unwrap(), Some(frame));
        assert!(start.elapsed() >= STALLED_SLOT_GRACE);
        assert_eq!((reader.skipped(), reader.dropped()), (1, 0));
    }

    #[test]
    fn bus_names_are_checked() {
        assert!(check_name("cell-1_a.b").is_ok());
        for bad in ["", "a/b", "..", ".hidden", "sp ace"] {
            assert!(matches!(
                check_name(bad),
                Err(CanError::InvalidBusName { .. })
            ));
        }
    }
}
