//! The LeRobot tables of `vita score --format lerobot` and `vita relabel --format lerobot`.

/// The LeRobot table of `store` (`vita score` and `vita relabel --format lerobot`).
pub(crate) fn write(
    method: &vita::Method,
    store: &std::path::Path,
    ids: &[String],
    out: &std::path::Path,
    columns: vita::lerobot::Columns,
    options: vita::ScoreOptions,
) -> anyhow::Result<()> {
    let plan = vita::lerobot::LeRobotPlan {
        store: store.to_path_buf(),
        ids: ids.to_vec(),
        out: out.to_path_buf(),
        columns,
        options,
    };
    let mut printer = crate::progress::Printer::default();
    vita::lerobot::write_lerobot_table(method, &plan, &mut |e| printer.show(e))?;
    Ok(())
}
