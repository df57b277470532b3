//! How much memory the process can still allocate: the kernel's `MemAvailable`, capped by
//! the room left under the process's cgroup v2 limit (a container's `--memory`), since past
//! either one an allocation aborts the process or the OOM killer ends it without a message.

/// Bytes available now, or `None` where the OS does not say (not Linux, no `/proc`).
pub fn available() -> Option<u64> {
    let host = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|s| mem_available(&s))?;
    Some(match cgroup_room() {
        Some(room) => host.min(room),
        None => host,
    })
}

/// Bytes as the refusals print them: "1.50 GiB".
pub fn gib(bytes: u64) -> String {
    format!("{:.2} GiB", bytes as f64 / (1u64 << 30) as f64)
}

/// `MemAvailable` of a `/proc/meminfo` text, in bytes.
fn mem_available(meminfo: &str) -> Option<u64> {
    let line = meminfo.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let mut words = line.split_whitespace().skip(1);
    let value: u64 = words.next()?.parse().ok()?;
    match words.next() {
        Some("kB") => value.checked_mul(1024),
        None => Some(value),
        Some(_) => None,
    }
}

/// Room under the cgroup v2 memory limit of this process, where one is set.
fn cgroup_room() -> Option<u64> {
    let own = std::fs::read_to_string("/proc/self/cgroup").ok()?;
    let path = own.lines().find_map(|l| l.strip_prefix("0::"))?.trim();
    // Inside a container's cgroup namespace the path is `/`; a process of the host sees its
    // own slice.
    let dirs = [
        format!("/sys/fs/cgroup{}", path.trim_end_matches('/')),
        "/sys/fs/cgroup".to_string(),
    ];
    dirs.iter().find_map(|dir| {
        let max = std::fs::read_to_string(format!("{dir}/memory.max")).ok()?;
        let current = std::fs::read_to_string(format!("{dir}/memory.current")).ok()?;
        room(&max, &current)
    })
}

/// `memory.max − memory.current`; `None` when the limit is `max` (none) or unreadable.
fn room(max: &str, current: &str) -> Option<u64> {
    let max: u64 = max.trim().parse().ok()?;
    let current: u64 = current.trim().parse().ok()?;
    Some(max.saturating_sub(current))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_mem_available_in_bytes() {
        let text = "MemTotal:       24000000 kB\nMemFree:         1000 kB\n\
                    MemAvailable:   20000000 kB\nBuffers: 5 kB\n";
        assert_eq!(mem_available(text), Some(20_000_000 * 1024));
        assert_eq!(mem_available("MemTotal: 5 kB\n"), None);
        assert_eq!(mem_available("MemAvailable: lots kB\n"), None);
    }

    #[test]
    fn cgroup_room_is_the_limit_less_the_usage() {
        assert_eq!(room("1073741824\n", "73741824\n"), Some(1_000_000_000));
        assert_eq!(room("max\n", "73741824\n"), None);
        assert_eq!(room("100\n", "200\n"), Some(0));
    }

    #[test]
    fn this_machine_reports_some_memory() {
        if cfg!(target_os = "linux") {
            let bytes = available().expect("Linux has /proc/meminfo");
            assert!(bytes > 0);
        }
    }
}
