//! A minimal safe wrapper over ALE's C interface, with the settings `ale`'s own wrapper hides.

use std::ffi::CString;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// Held while an emulator is made or freed. ALE keeps state shared by all instances that its
/// construction writes (Stella's `Cartridge::myAboutString`, a static `std::string` assigned on
/// every ROM load): emulators made at once on several threads corrupted the heap. Playing needs
/// no lock.
static CONSTRUCTION: Mutex<()> = Mutex::new(());

/// One ALE emulator instance. Not `Send`: ALE must be used on the thread that created it.
pub(crate) struct Emulator {
    ptr: *mut ale_sys::ALEInterface,
}

/// Settings applied before the ROM is loaded.
pub(crate) struct EmulatorSettings {
    pub frame_skip: u32,
    pub repeat_action_probability: f32,
    pub random_seed: i32,
    pub max_frames_per_episode: u32,
}

impl Emulator {
    /// Creates an emulator with Pong loaded under `settings`.
    pub fn pong(settings: &EmulatorSettings) -> std::io::Result<Self> {
        // The banner and the "mismatched MD5" warning for the bundled ROM are not errors.
        let _guard = CONSTRUCTION.lock().unwrap_or_else(|e| e.into_inner());
        ale::Ale::set_logger_mode(ale::LoggerMode::Error);
        // SAFETY: ALE_new returns a fresh instance, owned by this struct and freed in Drop.
        let ptr = unsafe { ale_sys::ALE_new() };
        if ptr.is_null() {
            return Err(std::io::Error::other("ALE could not create an emulator"));
        }
        let mut emulator = Self { ptr };
        emulator.load_pong(settings)?;
        Ok(emulator)
    }

    /// Applies `settings` and (re)loads the ROM, which resets the emulator and its random generator.
    fn load_pong(&mut self, settings: &EmulatorSettings) -> std::io::Result<()> {
        self.set_int("frame_skip", settings.frame_skip as i32);
        self.set_float(
            "repeat_action_probability",
            settings.repeat_action_probability,
        );
        self.set_int("random_seed", settings.random_seed);
        self.set_int(
            "max_num_frames_per_episode",
            settings.max_frames_per_episode as i32,
        );
        // ALE loads ROMs from files and picks the game from the file name, so the bundled
        // ROM is written to a private folder as `pong.bin` for the duration of the load.
        static NEXT: AtomicU64 = AtomicU64::new(0);
        let dir: PathBuf = std::env::temp_dir().join(format!(
            "pixel-perfect-rom-{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&dir)?;
        let rom = ale::BundledRom::Pong;
        let path = dir.join(rom.filename());
        let written = std::fs::write(&path, rom.data());
        let result = written.and_then(|()| {
            let c_path =
                CString::new(path.to_string_lossy().into_owned()).map_err(std::io::Error::other)?;
            // SAFETY: the pointer is valid and the path a NUL-terminated string that outlives the call.
            unsafe { ale_sys::loadROM(self.ptr, c_path.as_ptr()) };
            Ok(())
        });
        let _ = std::fs::remove_dir_all(&dir);
        result
    }

    fn set_int(&mut self, key: &str, value: i32) {
        let key = CString::new(key).expect("setting names have no NUL");
        // SAFETY: valid pointer and NUL-terminated key.
        unsafe { ale_sys::setInt(self.ptr, key.as_ptr(), value) };
    }

    fn set_float(&mut self, key: &str, value: f32) {
        let key = CString::new(key).expect("setting names have no NUL");
        // SAFETY: valid pointer and NUL-terminated key.
        unsafe { ale_sys::setFloat(self.ptr, key.as_ptr(), value) };
    }

    /// Plays `action` (a raw ALE action id) for `frame_skip` frames; returns the summed reward.
    pub fn act(&mut self, action: i32) -> i32 {
        // SAFETY: valid pointer; the caller only passes ids from Pong's legal set.
        unsafe { ale_sys::act(self.ptr, action) }
    }

    pub fn is_game_over(&mut self) -> bool {
        // SAFETY: valid pointer.
        unsafe { ale_sys::game_over(self.ptr) }
    }

    pub fn reset_game(&mut self) {
        // SAFETY: valid pointer.
        unsafe { ale_sys::reset_game(self.ptr) }
    }

    /// The emulator's state (machine, cartridge and frame counters), to return to later.
    pub fn clone_state(&mut self) -> EmulatorState {
        // SAFETY: valid pointer; ALE allocates the state, which EmulatorState frees.
        EmulatorState {
            ptr: unsafe { ale_sys::cloneState(self.ptr) },
        }
    }

    /// Returns the emulator to `state`, frame counters included.
    pub fn restore_state(&mut self, state: &EmulatorState) {
        // SAFETY: both pointers are valid; ALE only reads the state.
        unsafe { ale_sys::restoreState(self.ptr, state.ptr) }
    }

    pub fn episode_frame_number(&mut self) -> u64 {
        // SAFETY: valid pointer.
        unsafe { ale_sys::getEpisodeFrameNumber(self.ptr) as u64 }
    }

    /// Writes the screen as palette indices into `indices` (at least 210 x 160 bytes): a plain
    /// copy, cheaper than the RGB conversion.
    pub fn screen_indices(&mut self, indices: &mut [u8]) {
        assert!(indices.len() >= crate::SCREEN_HEIGHT * crate::SCREEN_WIDTH);
        // SAFETY: valid pointer; the buffer holds a whole screen, checked above.
        unsafe { ale_sys::getScreen(self.ptr, indices.as_mut_ptr()) }
    }

    /// Writes the screen's luminance into `gray` (at least 210 x 160 bytes): ALE's palette
    /// grayscale, what [`crate::atari::grayscale`] gives of the RGB screen.
    pub fn screen_grayscale(&mut self, gray: &mut [u8]) {
        assert!(gray.len() >= crate::SCREEN_HEIGHT * crate::SCREEN_WIDTH);
        // SAFETY: valid pointer; the buffer holds a whole screen, checked above.
        unsafe { ale_sys::getScreenGrayscale(self.ptr, gray.as_mut_ptr()) }
    }

    /// Writes the screen as RGB into `rgb` (at least 210 x 160 x 3 bytes).
    pub fn screen_rgb(&mut self, rgb: &mut [u8]) {
        assert!(rgb.len() >= crate::SCREEN_HEIGHT * crate::SCREEN_WIDTH * 3);
        // SAFETY: valid pointer; the buffer holds a whole screen, checked above.
        unsafe { ale_sys::getScreenRGB(self.ptr, rgb.as_mut_ptr()) }
    }
}

/// A saved emulator state, owned (freed on drop).
pub(crate) struct EmulatorState {
    ptr: *mut ale_sys::ALEState,
}

impl Drop for EmulatorState {
    fn drop(&mut self) {
        // SAFETY: the pointer came from cloneState and is freed exactly once.
        unsafe { ale_sys::deleteState(self.ptr) }
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        let _guard = CONSTRUCTION.lock().unwrap_or_else(|e| e.into_inner());
        // SAFETY: the pointer came from ALE_new and is freed exactly once.
        unsafe { ale_sys::ALE_del(self.ptr) }
    }
}
