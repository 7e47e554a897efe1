//! Paths a user's files name: resolved once, relative to the file that names them.

use std::path::{Path, PathBuf};

/// `p` relative to `base` (the folder of the file that names it: a study, a design), or `p` itself when absolute; every
/// `folder/..` pair is removed where `folder` is a real directory, not a symbolic link, so
/// the path names the same file and reads as a user would write it
/// (`studies/../data/x.csv` becomes `data/x.csv`).
pub fn resolve(base: &Path, p: &Path) -> PathBuf {
    use std::path::Component;
    if p.is_absolute() {
        return p.to_path_buf();
    }
    let mut out = PathBuf::new();
    for c in base.join(p).components() {
        let real_folder = || {
            matches!(out.components().next_back(), Some(Component::Normal(_)))
                && out.symlink_metadata().is_ok_and(|m| m.is_dir())
        };
        match c {
            Component::CurDir => {}
            Component::ParentDir if real_folder() => {
                out.pop();
            }
            c => out.push(c),
        }
    }
    if out.as_os_str().is_empty() {
        out.push(".");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::resolve;
    use std::path::Path;

    #[test]
    fn resolve_drops_folder_dotdot_pairs_of_real_folders_only() {
        let root = tempfile::tempdir().unwrap();
        let studies = root.path().join("studies");
        std::fs::create_dir(&studies).unwrap();
        // A real folder: `studies/../data/x.csv` names `data/x.csv`.
        assert_eq!(
            resolve(&studies, Path::new("../data/x.csv")),
            root.path().join("data/x.csv")
        );
        assert_eq!(
            resolve(&studies, Path::new("./a/./b.toml")),
            studies.join("a/b.toml")
        );
        // A missing folder is kept: the path stays what the user wrote.
        assert_eq!(
            resolve(&root.path().join("nowhere"), Path::new("../x")),
            root.path().join("nowhere/../x")
        );
        // Absolute paths are returned as given.
        assert_eq!(
            resolve(&studies, Path::new("/a/../b")),
            Path::new("/a/../b")
        );
    }

    #[cfg(unix)]
    #[test]
    fn resolve_keeps_dotdot_after_a_symbolic_link() {
        let root = tempfile::tempdir().unwrap();
        let target = root.path().join("deep/inner");
        std::fs::create_dir_all(&target).unwrap();
        let link = root.path().join("link");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        // `link/..` is `deep`, not `root`: removing the pair would name another file.
        assert_eq!(resolve(&link, Path::new("../x")), link.join("../x"));
    }
}
