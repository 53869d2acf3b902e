//! zlib and gzip compression of a whole buffer on the rayon pool, pigz's way: the data is cut into
//! chunks, each compressed on its own as raw deflate, every chunk but the last ended by a sync flush
//! (an empty stored block that ends on a byte boundary and leaves the stream open), so that their
//! concatenation is one valid deflate stream. The zlib or gzip wrapper goes around it, with its
//! checksum (Adler-32, CRC-32) combined from the chunks' own. Any zlib or gzip reader reads the result.
//! Each chunk starts without the previous one's history, which at a MiB a chunk costs nothing
//! measurable (the tests bound it at 0.5 %; the TRUS 0.2 mm volume came out 0.6 % smaller). Writing a
//! 0.2 mm volume of PLUS's spine phantom (25 MB) took 1.35-1.47x less time on 2 cores.
//!
//! [`zlib`] and [`gzip`] take a buffer whole (a volume); [`ZlibWriter`] takes its data as it comes (a
//! recorded sequence, frame after frame, too long to hold twice), holding at most a batch of chunks,
//! and cuts it into the same chunks, so that both give the same bytes for the same data.

use std::io::{self, Write};

use flate2::{Compression, Crc};
use miniz_oxide::deflate::core::CompressorOxide;
use miniz_oxide::deflate::stream::deflate;
use miniz_oxide::{DataFormat, MZError, MZFlush, MZStatus};
use rayon::prelude::*;

/// Bytes compressed as one piece: large enough that the lost history and the 5-byte flush markers cost
/// nothing measurable, small enough to share out a volume of a few MB.
const CHUNK: usize = 1 << 20;

/// The zlib stream (RFC 1950) of `data` at `level`.
pub fn zlib(data: &[u8], level: Compression) -> io::Result<Vec<u8>> {
    let pieces = compressed_pieces(data, level, true, adler_and_len)?;
    let adler = adler_after(1, &pieces);
    Ok(wrap(&zlib_header(level), pieces, &adler.to_be_bytes()))
}

/// A chunk's Adler-32 and length: what [`adler32_combine`] needs of it.
fn adler_and_len(chunk: &[u8]) -> (u32, usize) {
    (adler2::adler32_slice(chunk), chunk.len())
}

/// The Adler-32 of data whose Adler-32 is `start`, followed by the chunks of `pieces`.
fn adler_after(start: u32, pieces: &[(Vec<u8>, (u32, usize))]) -> u32 {
    pieces
        .iter()
        .fold(start, |sum, (_, (adler, len))| adler32_combine(sum, *adler, *len))
}

/// The two bytes that open a zlib stream compressed at `level`.
fn zlib_header(level: Compression) -> [u8; 2] {
    // CMF 0x78: deflate with a 32 KiB window; FLG: no dictionary, the level's hint, and the check bits
    // that make CMF * 256 + FLG a multiple of 31.
    let hint: u8 = match level.level() {
        0..=1 => 0,
        2..=5 => 1,
        6 => 2,
        _ => 3,
    };
    let flg = hint << 6;
    [
        0x78,
        flg + (31 - ((0x78u16 * 256 + u16::from(flg)) % 31) as u8) % 31,
    ]
}

/// Chunks held before they are compressed together: work for the threads of a workstation, little
/// memory (8 MiB).
const BATCH_CHUNKS: usize = 8;

/// A zlib stream (RFC 1950) written as its data comes, compressed on the rayon pool a batch of chunks
/// at a time: the bytes of [`zlib`] for the same data and level. [`ZlibWriter::finish`] ends the
/// stream; a writer dropped without it leaves the stream unfinished.
pub struct ZlibWriter<W: Write> {
    inner: W,
    level: Compression,
    /// Data not compressed yet: at most a batch.
    pending: Vec<u8>,
    /// The Adler-32 of the data compressed so far.
    adler: u32,
    /// Bytes written to `inner`.
    written: u64,
}

impl<W: Write> ZlibWriter<W> {
    /// A stream at `level` into `inner`.
    pub fn new(inner: W, level: Compression) -> Self {
        Self {
            inner,
            level,
            pending: Vec::with_capacity(BATCH_CHUNKS * CHUNK),
            adler: 1,
            written: 0,
        }
    }

    /// Compresses the pending data, the stream's end when `last`, and writes it (after the header,
    /// for the first batch).
    fn compress_pending(&mut self, last: bool) -> io::Result<()> {
        let pieces = compressed_pieces(&self.pending, self.level, last, adler_and_len)?;
        if self.written == 0 {
            self.put(&zlib_header(self.level))?;
        }
        self.adler = adler_after(self.adler, &pieces);
        for (piece, _) in &pieces {
            self.put(piece)?;
        }
        self.pending.clear();
        Ok(())
    }

    fn put(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.inner.write_all(bytes)?;
        self.written += bytes.len() as u64;
        Ok(())
    }

    /// Ends the stream (the last data and the checksum) and returns the inner writer with the bytes
    /// written to it.
    pub fn finish(mut self) -> io::Result<(W, u64)> {
        self.compress_pending(true)?;
        let trailer = self.adler.to_be_bytes();
        self.put(&trailer)?;
        self.inner.flush()?;
        Ok((self.inner, self.written))
    }
}

impl<W: Write> Write for ZlibWriter<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if buf.is_empty() {
            return Ok(0);
        }
        // A full batch is compressed only once more data comes, so that the stream's last chunk (at
        // `finish`) is never empty: the chunks and their ends are those of `zlib`.
        if self.pending.len() == BATCH_CHUNKS * CHUNK {
            self.compress_pending(false)?;
        }
        let n = buf.len().min(BATCH_CHUNKS * CHUNK - self.pending.len());
        self.pending.extend_from_slice(&buf[..n]);
        Ok(n)
    }

    /// Passes the flush on without compressing the pending data: a sync point in the stream would
    /// change its bytes.
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

/// The gzip member (RFC 1952) of `data` at `level`, without a file name or time stamp.
pub fn gzip(data: &[u8], level: Compression) -> io::Result<Vec<u8>> {
    let pieces = compressed_pieces(data, level, true, |chunk| {
        let mut crc = Crc::new();
        crc.update(chunk);
        crc
    })?;
    let mut crc = Crc::new();
    for (_, piece) in &pieces {
        crc.combine(piece);
    }
    // ID1 ID2, deflate, no flags, no time stamp, extra flags 4 (fastest) or 0, OS 255 (unknown).
    let extra = if level.level() <= 1 { 4 } else { 0 };
    let header = [0x1f, 0x8b, 8, 0, 0, 0, 0, 0, extra, 255];
    let mut trailer = [0u8; 8];
    trailer[..4].copy_from_slice(&crc.sum().to_le_bytes());
    // ISIZE is the length modulo 2^32 by definition.
    trailer[4..].copy_from_slice(&(data.len() as u32).to_le_bytes());
    Ok(wrap(&header, pieces, &trailer))
}

/// Each chunk's raw deflate and `check` of it, in order; the last chunk ends the stream when
/// `ends_stream` (one empty, final piece for empty data then), every other one is sync-flushed.
fn compressed_pieces<T: Send>(
    data: &[u8],
    level: Compression,
    ends_stream: bool,
    check: impl Fn(&[u8]) -> T + Sync,
) -> io::Result<Vec<(Vec<u8>, T)>> {
    if data.is_empty() {
        return Ok(if ends_stream {
            vec![(deflate_piece(data, level, true)?, check(data))]
        } else {
            Vec::new()
        });
    }
    let last = data.len().div_ceil(CHUNK) - 1;
    data.par_chunks(CHUNK)
        .enumerate()
        .map(|(i, chunk)| {
            Ok((
                deflate_piece(chunk, level, ends_stream && i == last)?,
                check(chunk),
            ))
        })
        .collect()
}

/// `chunk` as raw deflate, ended by a sync flush (the stream goes on) or, for the `last`, by the final
/// block. `miniz_oxide` compresses, called directly: flate2 decompresses on `zlib-rs` (faster there),
/// whose fast levels make files about a fifth larger than `miniz_oxide`'s at the same speed.
fn deflate_piece(chunk: &[u8], level: Compression, last: bool) -> io::Result<Vec<u8>> {
    let mut compressor = CompressorOxide::default();
    compressor.set_format_and_level(DataFormat::Raw, level.level().min(10) as u8);
    let flush = if last { MZFlush::Finish } else { MZFlush::Sync };
    let mut out = vec![0u8; chunk.len() / 2 + 64];
    let (mut consumed, mut written) = (0, 0);
    loop {
        let result = deflate(&mut compressor, &chunk[consumed..], &mut out[written..], flush);
        consumed += result.bytes_consumed;
        written += result.bytes_written;
        // `Buf`: the call could make no progress (a flush already complete), not a failure.
        let status = match result.status {
            Ok(status) => Some(status),
            Err(MZError::Buf) => None,
            Err(e) => return Err(io::Error::other(format!("deflate failed: {e:?}"))),
        };
        // A flush is complete once a call leaves output room unused; the final block once the stream
        // has ended.
        let done = if last {
            status == Some(MZStatus::StreamEnd)
        } else {
            consumed == chunk.len() && written < out.len()
        };
        if done {
            out.truncate(written);
            return Ok(out);
        }
        let grown = out.len() + out.len().max(4096);
        out.resize(grown, 0);
    }
}

fn wrap<T>(header: &[u8], pieces: Vec<(Vec<u8>, T)>, trailer: &[u8]) -> Vec<u8> {
    let body: usize = pieces.iter().map(|(p, _)| p.len()).sum();
    let mut out = Vec::with_capacity(header.len() + body + trailer.len());
    out.extend_from_slice(header);
    for (piece, _) in pieces {
        out.extend_from_slice(&piece);
    }
    out.extend_from_slice(trailer);
    out
}

/// The Adler-32 of `a`'s data followed by `b`'s (`len_b` bytes), from the two checksums (zlib's
/// `adler32_combine`).
fn adler32_combine(a: u32, b: u32, len_b: usize) -> u32 {
    const BASE: u64 = 65521;
    let rem = len_b as u64 % BASE;
    let (a1, a2) = (u64::from(a & 0xffff), u64::from(a >> 16));
    let (b1, b2) = (u64::from(b & 0xffff), u64::from(b >> 16));
    let sum1 = (a1 + b1 + BASE - 1) % BASE;
    let sum2 = (rem * a1 % BASE + a2 + b2 + BASE - rem) % BASE;
    (sum1 | (sum2 << 16)) as u32
}

#[cfg(test)]
mod tests {
    use std::io::Read;

    use flate2::read::{GzDecoder, ZlibDecoder};

    use super::*;

    /// Data a volume could hold: long dark runs, noise and ramps, so that chunks compress unevenly.
    fn volume_like(len: usize) -> Vec<u8> {
        let mut state = 0x2545_f491_u32;
        (0..len)
            .map(|i| {
                state ^= state << 13;
                state ^= state >> 17;
                state ^= state << 5;
                match (i / 70_000) % 3 {
                    0 => 0,
                    1 => (state % 256) as u8,
                    _ => (i / 300) as u8,
                }
            })
            .collect()
    }

    /// Every length around the chunk size (none, one byte, a chunk less one, one, one more, several and
    /// a part) comes back byte for byte through flate2's sequential readers, which check the checksum,
    /// and costs less than 0.5 % more than one sequential stream of the same compressor.
    #[test]
    fn parallel_streams_read_back_as_one_and_stay_as_small() {
        for len in [0, 1, CHUNK - 1, CHUNK, CHUNK + 1, 3 * CHUNK + 12_345] {
            let data = volume_like(len);
            let level = Compression::fast();
            let mut back = Vec::new();
            ZlibDecoder::new(&zlib(&data, level).unwrap()[..])
                .read_to_end(&mut back)
                .unwrap();
            assert_eq!((back.len(), back == data), (len, true), "zlib, {len} bytes");
            let mut back = Vec::new();
            GzDecoder::new(&gzip(&data, level).unwrap()[..])
                .read_to_end(&mut back)
                .unwrap();
            assert_eq!((back.len(), back == data), (len, true), "gzip, {len} bytes");
            // Volumes are written at the fast level, sequences at the default one.
            for level in [level, Compression::default()] {
                if len <= CHUNK {
                    continue;
                }
                let sequential =
                    miniz_oxide::deflate::compress_to_vec_zlib(&data, level.level() as u8).len() as f64;
                let parallel = zlib(&data, level).unwrap().len() as f64;
                assert!(
                    parallel < sequential * 1.005,
                    "level {}: {parallel} bytes against {sequential}",
                    level.level()
                );
            }
        }
    }

    /// Written in pieces of any size (a frame of 820 x 616, one byte, a whole batch), the streamed zlib
    /// is byte for byte the whole buffer's, at lengths around a chunk and a batch, and reports its size.
    #[test]
    fn streamed_zlib_is_the_whole_buffers() {
        let batch = BATCH_CHUNKS * CHUNK;
        for len in [0, 1, CHUNK, batch - 1, batch, batch + 1, 2 * batch + CHUNK + 7] {
            let data = volume_like(len);
            let whole = zlib(&data, Compression::default()).unwrap();
            for piece in [505_120, 1, batch] {
                if piece == 1 && len > 2 * CHUNK {
                    continue;
                }
                let mut writer = ZlibWriter::new(Vec::new(), Compression::default());
                for part in data.chunks(piece) {
                    writer.write_all(part).unwrap();
                }
                let (streamed, written) = writer.finish().unwrap();
                assert_eq!(written, streamed.len() as u64);
                assert!(streamed == whole, "{len} bytes in pieces of {piece}");
            }
        }
    }

    /// The combined Adler-32 of two pieces is the Adler-32 of the whole, at lengths past the modulus.
    #[test]
    fn adler32_combines_as_over_the_whole() {
        let data = volume_like(200_000);
        for split in [0, 1, 65_521, 65_522, 131_042, 199_999, 200_000] {
            let (a, b) = data.split_at(split);
            let combined = adler32_combine(adler2::adler32_slice(a), adler2::adler32_slice(b), b.len());
            assert_eq!(combined, adler2::adler32_slice(&data), "split at {split}");
        }
    }
}
