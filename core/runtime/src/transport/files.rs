//! The files iceoryx2 leaves in /dev/shm and its node folder under a prefix: who owns them,
//! and their removal when no process of the prefix is left.

use iceoryx2::prelude::*;

use super::TransportError;

/// Where iceoryx2 keeps its shared-memory files (POSIX shared memory on Linux).
const SHM_DIR: &str = "/dev/shm";

/// The shared-memory files under `prefix` with their metadata, and this process's user id.
fn files_under(prefix: &str) -> (Vec<(std::path::PathBuf, std::fs::Metadata)>, u32) {
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    let files = std::fs::read_dir(SHM_DIR)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .filter_map(|e| Some((e.path(), e.metadata().ok()?)))
        .collect();
    (files, me)
}

/// Refuses to share a prefix with another user: a file of theirs under it (say, a pre-created
/// or overwritten node-counter segment) could stop every pliant process of the prefix.
pub(super) fn refuse_foreign_files(prefix: &str) -> Result<(), TransportError> {
    use std::os::unix::fs::MetadataExt;
    let (files, me) = files_under(prefix);
    match files.into_iter().find(|(_, m)| m.uid() != me) {
        Some((path, m)) => Err(TransportError::ForeignFile {
            path: path.display().to_string(),
            uid: m.uid(),
        }),
        None => Ok(()),
    }
}

/// iceoryx2 0.10 creates its node-counter segment (`….global_mgmt`) writable by everyone
/// (and has no setting for it); every other file it makes is owner-only already. Make that one
/// owner-only too, so no other user can write it.
pub(super) fn restrict_to_owner(prefix: &str) {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let (files, me) = files_under(prefix);
    for (path, m) in files {
        let mgmt = path.to_string_lossy().ends_with(".global_mgmt");
        if mgmt && m.uid() == me && m.mode() & 0o077 != 0 {
            let _ = std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600));
        }
    }
}

/// When no process uses `prefix` any more (no live iceoryx2 node of it on this machine),
/// removes what is left under it: the resources of nodes whose process died without ending
/// them (by iceoryx2's own stale-resource removal, which frees their ports and the services no
/// one else holds), iceoryx2's node-counter segment (`….global_mgmt`, persistent by its
/// design) and the groups' wake words ([`crate::wake`], opened only by a process with a live
/// node). Nothing of a live node is touched. A process starting meanwhile loses
/// nothing: the counter is only mixed with the pid and the time into new node ids, and the
/// next node creates it again. Returns whether it removed anything.
pub fn remove_if_unused(prefix: &str) -> bool {
    let mut config = Config::default();
    let Ok(name) = FileName::new(prefix.as_bytes()) else {
        return false;
    };
    config.global.prefix = name;
    let (mut others, mut dead) = (0, Vec::new());
    let listed = Node::<ipc::Service>::list(&config, |state| {
        match state {
            NodeState::Dead(view) => dead.push(view),
            // Alive, or not ours to judge (another user's, half made): leave everything.
            _ => others += 1,
        }
        CallbackProgression::Continue
    });
    if listed.is_err() || others > 0 {
        return false;
    }
    let mut removed = false;
    for view in dead {
        removed |= view.try_remove_stale_resources().is_ok();
    }
    let (files, me) = files_under(prefix);
    for (path, m) in files {
        use std::os::unix::fs::MetadataExt;
        let name = path
            .file_name()
            .map_or(String::new(), |n| n.to_string_lossy().into_owned());
        let ours = name.ends_with(".global_mgmt")
            || name[prefix.len().min(name.len())..].starts_with(crate::wake::FILE_MARK);
        if ours && m.uid() == me {
            removed |= std::fs::remove_file(&path).is_ok();
        }
    }
    removed
}

/// Removes every file iceoryx2 left under `prefix` in /dev/shm and /tmp/iceoryx2.
/// Call it only when no process uses the prefix any more (tests, CI, after a run).
pub fn remove_files_with_prefix(prefix: &str) -> usize {
    fn walk(dir: &std::path::Path, prefix: &str, removed: &mut usize) {
        let Ok(rd) = std::fs::read_dir(dir) else {
            return;
        };
        for e in rd.flatten() {
            let p = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            let is_dir = e.file_type().map(|t| t.is_dir()).unwrap_or(false);
            if name.starts_with(prefix) {
                let r = if is_dir {
                    std::fs::remove_dir_all(&p)
                } else {
                    std::fs::remove_file(&p)
                };
                if r.is_ok() {
                    *removed += 1;
                }
            } else if is_dir {
                walk(&p, prefix, removed);
            }
        }
    }
    let mut removed = 0;
    walk(std::path::Path::new(SHM_DIR), prefix, &mut removed);
    walk(std::path::Path::new("/tmp/iceoryx2"), prefix, &mut removed);
    removed
}
