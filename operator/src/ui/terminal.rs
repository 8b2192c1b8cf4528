//! The real terminal: raw mode, the alternate screen and a hidden cursor, restored on drop
//! and before a panic message.

use std::io::{IsTerminal, Stdout};
use std::sync::Once;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ratatui::Terminal;
use ratatui::backend::CrosstermBackend;
use ratatui::crossterm::event::{self, Event};
use ratatui::crossterm::{cursor, execute, terminal};

use super::{UiAction, UiView, action_for, draw};

// ---------------------------------------------------------------------------------------------
// The real terminal.

/// Why the terminal UI could not start or run.
#[derive(Debug, thiserror::Error)]
pub enum UiError {
    /// Standard output is not a terminal.
    #[error("the terminal UI needs a terminal; use --headless")]
    NotATerminal,
    /// Another [`TerminalUi`] is already running in this process.
    #[error("the terminal UI is already running")]
    AlreadyRunning,
    /// Reading from or writing to the terminal failed.
    #[error("terminal I/O: {0}")]
    Io(#[from] std::io::Error),
}

/// The terminal is in raw mode / on the alternate screen because of a [`TerminalUi`].
pub(super) static ACTIVE: AtomicBool = AtomicBool::new(false);
static PANIC_HOOK: Once = Once::new();

/// Puts the terminal back: raw mode off, main screen, cursor shown. Best effort: every step
/// is tried even when an earlier one fails. Only acts while a [`TerminalUi`] is active.
pub(super) fn restore_terminal() {
    if ACTIVE.swap(false, Ordering::SeqCst) {
        let _ = terminal::disable_raw_mode();
        let mut out = std::io::stdout();
        let _ = execute!(out, terminal::LeaveAlternateScreen);
        let _ = execute!(out, cursor::Show);
    }
}

/// Like `ratatui::init`'s: restore the terminal before the panic message is printed (so it is
/// not lost on the alternate screen), then run the previous hook. Installed once.
pub(super) fn install_panic_hook() {
    PANIC_HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            restore_terminal();
            previous(info);
        }));
    });
}

/// Restores the terminal when dropped; owned by [`TerminalUi`] and declared after its
/// `Terminal`, so it runs last.
#[derive(Debug)]
pub(super) struct RestoreGuard;

impl Drop for RestoreGuard {
    fn drop(&mut self) {
        restore_terminal();
    }
}

/// The station's real terminal: raw mode, the alternate screen, a hidden cursor. Dropping it
/// restores all three, on every path (an error return, a panic unwinding through its owner).
#[derive(Debug)]
pub struct TerminalUi {
    terminal: Terminal<CrosstermBackend<Stdout>>,
    _restore: RestoreGuard,
}

impl TerminalUi {
    /// Takes over the terminal: raw mode, alternate screen, hidden cursor.
    ///
    /// # Errors
    /// [`UiError::NotATerminal`] when stdout is not a terminal, [`UiError::AlreadyRunning`]
    /// when another `TerminalUi` is alive, [`UiError::Io`] when the terminal refuses (the
    /// terminal is restored before returning).
    pub fn start() -> Result<TerminalUi, UiError> {
        if !std::io::stdout().is_terminal() {
            return Err(UiError::NotATerminal);
        }
        if ACTIVE
            .compare_exchange(false, true, Ordering::SeqCst, Ordering::SeqCst)
            .is_err()
        {
            return Err(UiError::AlreadyRunning);
        }
        // From here on, dropping the guard (on any early return) undoes whatever was done.
        let restore = RestoreGuard;
        install_panic_hook();
        terminal::enable_raw_mode()?;
        // Cleared here rather than with `Terminal::clear`, which asks the terminal for the
        // cursor position (and waits seconds for an answer from a terminal that gives none).
        execute!(
            std::io::stdout(),
            terminal::EnterAlternateScreen,
            terminal::Clear(terminal::ClearType::All),
            cursor::Hide
        )?;
        let mut term = Terminal::new(CrosstermBackend::new(std::io::stdout()))?;
        term.hide_cursor()?;
        Ok(TerminalUi {
            terminal: term,
            _restore: restore,
        })
    }

    /// Draws one screen of `view` (resizing to the terminal first).
    ///
    /// # Errors
    /// [`UiError::Io`] when writing to the terminal fails.
    pub fn draw(&mut self, view: &UiView) -> Result<(), UiError> {
        self.terminal.draw(|frame| draw(frame, view))?;
        Ok(())
    }

    /// Waits at most `timeout` for a key that maps to an action and returns it; `None` when
    /// none came. Other events (resizes, unmapped keys, releases) are consumed and ignored;
    /// the next [`TerminalUi::draw`] picks up a new size by itself.
    ///
    /// # Errors
    /// [`UiError::Io`] when reading the terminal's events fails.
    pub fn poll_action(&mut self, timeout: Duration) -> Result<Option<UiAction>, UiError> {
        let deadline = Instant::now().checked_add(timeout);
        // Bounded, so a flood of events cannot hold the caller far beyond the deadline.
        for _ in 0..256 {
            let remaining = match deadline {
                Some(d) => d.saturating_duration_since(Instant::now()),
                None => timeout,
            };
            if !event::poll(remaining)? {
                return Ok(None);
            }
            if let Event::Key(key) = event::read()?
                && let Some(action) = action_for(key)
            {
                return Ok(Some(action));
            }
        }
        Ok(None)
    }
}
