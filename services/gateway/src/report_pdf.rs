//! The printable report of one exam: a single A4 page of PDF, written directly with pdf-writer.
//!
//! [`render`] is pure (no clock, no files, no network): everything on the page comes from the
//! [`ReportPdf`] it is given, already formatted for reading.
//!
//! * Text is set in the base-14 fonts Helvetica and Helvetica-Bold (Type1, WinAnsiEncoding, not
//!   embedded): every reader has them and `pdftotext` extracts the words. Strings are encoded to
//!   WinAnsi; a character it lacks becomes a close ASCII spelling ("≥" → ">=") or '?'.
//! * Lines wrap within the margins, measured with Helvetica's AFM widths; each field is capped
//!   to a few lines (the last one ends in "…") and the image shrinks if it must, so the page
//!   never overflows however long the fields.
//! * The best frame is embedded as-is (DCTDecode, no re-encoding): its size and colour space
//!   (grey or RGB) come from the JPEG's headers, read with zune-jpeg.
//!
//! Layout, top to bottom: title and institution; the patient and exam identifiers; the best
//! frame; the result (both diameters, classification, recommendation, guideline); a footer with
//! the device, the software version, who printed it and when, and the sentence "Automated
//! screening result: to be confirmed by a physician."

use pdf_writer::{Content, Filter, Finish, Name, Pdf, Rect, Ref, Str, TextStr};
use zune_jpeg::JpegDecoder;
use zune_jpeg::zune_core::bytestream::ZCursor;

/// One exam's printable report (everything already formatted for reading).
pub struct ReportPdf<'a> {
    /// The report's heading, e.g. "Abdominal aortic aneurysm screening".
    pub title: &'a str,
    /// The screening centre, printed under the title.
    pub institution: Option<&'a str>,
    /// The patient's name from the worklist; `None` in the pseudonym flow.
    pub patient_name: Option<&'a str>,
    /// The worklist's Patient ID, or the pseudonym (when `patient_name` is `None`).
    pub patient_id: &'a str,
    /// The worklist's accession number, if the exam came from one.
    pub accession_number: Option<&'a str>,
    /// The exam's ID.
    pub exam_id: &'a str,
    /// When the exam ran, e.g. "2026-12-23 14:03:12 UTC".
    pub exam_time: &'a str,
    /// How the exam ended: "completed", "aborted", …
    pub outcome: &'a str,
    /// Why it ended that way; empty when completed.
    pub reason: &'a str,
    /// The best frame: a baseline JPEG (RGB or grey) with the overlay burned in.
    pub best_frame_jpeg: Option<&'a [u8]>,
    /// The enclosing-circle diameter, in millimetres.
    pub mec_diameter_mm: Option<f64>,
    /// The obliquity-corrected (ellipse minor axis) diameter, in millimetres.
    pub minor_diameter_mm: Option<f64>,
    /// The diameter's classification.
    pub classification: &'a str,
    /// What follows from it.
    pub recommendation: &'a str,
    /// Where the thresholds and intervals come from.
    pub guideline: &'a str,
    /// The robot cell's model and serial.
    pub device: &'a str,
    /// The software that measured and printed it.
    pub software_version: &'a str,
    /// Who printed the report and when, e.g. "printed 2026-12-23 14:05 UTC by alice".
    pub generated: &'a str,
}

/// Why a report could not be rendered.
#[derive(Debug, thiserror::Error)]
pub enum PdfError {
    /// The best frame is not a JPEG a PDF reader can show; the message says what is wrong.
    #[error("the best frame cannot be embedded: {0}")]
    Image(String),
}

/// Renders `report` as one A4 page of PDF.
///
/// # Errors
/// [`PdfError::Image`] when the best frame's JPEG headers cannot be read, or it is neither grey
/// nor RGB (e.g. CMYK).
pub fn render(report: &ReportPdf) -> Result<Vec<u8>, PdfError> {
    let image = report.best_frame_jpeg.map(|jpeg| probe(jpeg).map(|info| (jpeg, info))).transpose()?;
    let page = layout(report, image.as_ref().map(|(_, info)| info));

    let catalog_id = Ref::new(1);
    let pages_id = Ref::new(2);
    let page_id = Ref::new(3);
    let regular_id = Ref::new(4);
    let bold_id = Ref::new(5);
    let content_id = Ref::new(6);
    let info_id = Ref::new(7);
    let image_id = Ref::new(8);

    let mut pdf = Pdf::new();
    pdf.catalog(catalog_id).pages(pages_id);
    pdf.pages(pages_id).kids([page_id]).count(1);
    let mut p = pdf.page(page_id);
    p.media_box(Rect::new(0.0, 0.0, PAGE_W, PAGE_H));
    p.parent(pages_id);
    p.contents(content_id);
    let mut resources = p.resources();
    resources.fonts().pair(Face::Regular.resource(), regular_id).pair(Face::Bold.resource(), bold_id);
    if image.is_some() {
        resources.x_objects().pair(IMAGE, image_id);
    }
    resources.finish();
    p.finish();
    for (id, face) in [(regular_id, Face::Regular), (bold_id, Face::Bold)] {
        pdf.type1_font(id).base_font(face.base_font()).encoding_predefined(Name(b"WinAnsiEncoding"));
    }
    let doc_title = format!("{} \u{2014} {}", report.title, report.exam_id);
    pdf.document_info(info_id).title(TextStr(&doc_title)).producer(TextStr("aorta gateway"));

    if let Some((jpeg, info)) = &image {
        let mut xobject = pdf.image_xobject(image_id, jpeg);
        xobject.filter(Filter::DctDecode);
        xobject.width(i32::from(info.width));
        xobject.height(i32::from(info.height));
        if info.grey {
            xobject.color_space().device_gray();
        } else {
            xobject.color_space().device_rgb();
        }
        xobject.bits_per_component(8);
        xobject.finish();
    }

    let mut content = Content::new();
    content.set_line_width(0.5).set_stroke_gray(0.6);
    for &y in &page.rules {
        content.move_to(MARGIN, y).line_to(PAGE_W - MARGIN, y).stroke();
    }
    if let Some(r) = &page.image {
        content.save_state();
        content.transform([r.w, 0.0, 0.0, r.h, r.x, r.y]);
        content.x_object(IMAGE);
        content.restore_state();
        content.rect(r.x, r.y, r.w, r.h).stroke();
    }
    for line in &page.lines {
        content.set_fill_gray(line.style.gray);
        content.begin_text();
        content.set_font(line.style.face.resource(), line.style.size);
        content.next_line(line.x, line.y);
        content.show(Str(&line.text));
        content.end_text();
    }
    pdf.stream(content_id, &content.finish());
    Ok(pdf.finish())
}

/// What the page needs to know of the best frame, read from its JPEG headers.
#[derive(Debug, Clone, Copy, PartialEq)]
struct JpegInfo {
    /// Width in pixels.
    width: u16,
    /// Height in pixels.
    height: u16,
    /// One component (DeviceGray) rather than three (DeviceRGB).
    grey: bool,
}

/// Reads the JPEG's headers: its size and whether a PDF reader can show it as grey or RGB.
fn probe(jpeg: &[u8]) -> Result<JpegInfo, PdfError> {
    let mut decoder = JpegDecoder::new(ZCursor::new(jpeg));
    decoder.decode_headers().map_err(|e| {
        // zune-jpeg's messages may come quoted, or end in a newline.
        let why = e.to_string();
        PdfError::Image(format!("its JPEG headers cannot be read: {}", why.trim().trim_matches('"')))
    })?;
    let info = decoder.info().ok_or_else(|| PdfError::Image("its JPEG headers describe no image".to_string()))?;
    let grey = match info.components {
        1 => true,
        3 => false,
        n => {
            return Err(PdfError::Image(format!(
                "the JPEG has {n} colour components; only grey (1) or RGB (3) can be shown"
            )));
        }
    };
    Ok(JpegInfo { width: info.width, height: info.height, grey })
}

/// A4 width, in points.
const PAGE_W: f32 = 595.28;
/// A4 height, in points.
const PAGE_H: f32 = 841.89;
/// One millimetre, in points.
const MM: f32 = 72.0 / 25.4;
/// The margin on every side: 20 mm.
const MARGIN: f32 = 20.0 * MM;
/// The width text may fill.
const TEXT_W: f32 = PAGE_W - 2.0 * MARGIN;
/// The best frame's box: it is scaled to fit, keeping its aspect ratio.
const IMAGE_MAX_W: f32 = 80.0 * MM;
/// See [`IMAGE_MAX_W`].
const IMAGE_MAX_H: f32 = 80.0 * MM;
/// Space between the blocks.
const GAP: f32 = 14.0;
/// The XObject name of the best frame.
const IMAGE: Name<'static> = Name(b"Im1");
/// Where WinAnsi has "…", which ends a field cut short.
const ELLIPSIS: u8 = 0x85;

/// The most lines each field may take (the last one then ends in "…"); with these the fullest
/// report still leaves the image most of its box (see the tests).
mod max_lines {
    /// The title.
    pub const TITLE: usize = 2;
    /// A name or an identifier, the reason, the classification.
    pub const SHORT: usize = 2;
    /// The recommendation.
    pub const RECOMMENDATION: usize = 6;
    /// The guideline.
    pub const GUIDELINE: usize = 3;
    /// The institution, the exam time, the outcome, a diameter, each footer line.
    pub const ONE: usize = 1;
}

/// One of the two fonts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Face {
    /// Helvetica.
    Regular,
    /// Helvetica-Bold.
    Bold,
}

impl Face {
    /// The page's resource name for the font.
    fn resource(self) -> Name<'static> {
        match self {
            Face::Regular => Name(b"F1"),
            Face::Bold => Name(b"F2"),
        }
    }

    /// The base-14 font's PostScript name.
    fn base_font(self) -> Name<'static> {
        match self {
            Face::Regular => Name(b"Helvetica"),
            Face::Bold => Name(b"Helvetica-Bold"),
        }
    }

    /// The advance widths, in 1/1000 em, of WinAnsi codes 32 to 255.
    fn widths(self) -> &'static [u16; 224] {
        match self {
            Face::Regular => &HELVETICA_WIDTHS,
            Face::Bold => &HELVETICA_BOLD_WIDTHS,
        }
    }
}

/// How a line of text looks.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Style {
    /// The font.
    face: Face,
    /// The font size, in points.
    size: f32,
    /// The height the line takes, in points.
    leading: f32,
    /// The fill colour: 0 black, 1 white.
    gray: f32,
}

impl Style {
    /// The width of WinAnsi `text` in this style, in points.
    fn width(&self, text: &[u8]) -> f32 {
        let widths = self.face.widths();
        // Codes under 32 are never written (see `winansi`); count them as the widest glyph.
        let units: u32 =
            text.iter().map(|&b| b.checked_sub(32).map_or(1000, |i| u32::from(widths[usize::from(i)]))).sum();
        units as f32 * self.size / 1000.0
    }
}

/// The report's title.
const TITLE: Style = Style { face: Face::Bold, size: 18.0, leading: 22.0, gray: 0.0 };
/// The institution, under the title.
const SUBTITLE: Style = Style { face: Face::Regular, size: 12.0, leading: 16.0, gray: 0.3 };
/// A block's heading.
const HEADING: Style = Style { face: Face::Bold, size: 11.0, leading: 17.0, gray: 0.0 };
/// A row's label.
const LABEL: Style = Style { face: Face::Bold, size: 10.0, leading: 14.0, gray: 0.25 };
/// A row's value.
const BODY: Style = Style { face: Face::Regular, size: 10.0, leading: 14.0, gray: 0.0 };
/// The caption under the image, or the line in its place.
const CAPTION: Style = Style { face: Face::Regular, size: 8.5, leading: 12.0, gray: 0.35 };
/// The footer's sentence.
const FOOTER_BOLD: Style = Style { face: Face::Bold, size: 9.0, leading: 13.0, gray: 0.0 };
/// The footer's other lines.
const FOOTER: Style = Style { face: Face::Regular, size: 8.5, leading: 11.0, gray: 0.3 };
/// Space after each row.
const ROW_GAP: f32 = 2.0;

/// One line of text on the page.
#[derive(Debug, Clone, PartialEq)]
struct Line {
    /// Its style.
    style: Style,
    /// The left end of its baseline, in points from the page's bottom left.
    x: f32,
    /// See `x`.
    y: f32,
    /// The WinAnsi bytes.
    text: Vec<u8>,
}

/// Where the best frame goes, in points from the page's bottom left.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Placed {
    /// Left.
    x: f32,
    /// Bottom.
    y: f32,
    /// Width.
    w: f32,
    /// Height.
    h: f32,
}

/// Everything on the page.
#[derive(Debug, Default)]
struct Page {
    /// The text.
    lines: Vec<Line>,
    /// Horizontal rules across the text width, by height.
    rules: Vec<f32>,
    /// The best frame, if there is one.
    image: Option<Placed>,
}

/// A run of lines laid out from its top (y = 0) downwards, placed on the page afterwards.
#[derive(Debug, Default)]
struct Block {
    /// The lines, `y` relative to the block's top.
    lines: Vec<Line>,
    /// Rules, relative to the block's top.
    rules: Vec<f32>,
    /// The top of the next line: minus the height so far.
    y: f32,
}

impl Block {
    /// Adds one line at `x`, which must fit.
    fn line(&mut self, style: Style, x: f32, text: Vec<u8>) {
        self.lines.push(Line { style, x, y: self.y - style.size, text });
        self.y -= style.leading;
    }

    /// Adds `text` wrapped to the text width, at most `max` lines.
    fn paragraph(&mut self, style: Style, text: &str, max: usize) {
        for line in wrap(&winansi(text), style, TEXT_W, max) {
            self.line(style, MARGIN, line);
        }
    }

    /// Adds a label and its value, wrapped in the value column (`label_w` from the margin).
    fn row(&mut self, label_w: f32, label: &str, value: &str, max: usize) {
        let value = if value.trim().is_empty() { "\u{2014}" } else { value };
        self.lines.push(Line { style: LABEL, x: MARGIN, y: self.y - LABEL.size, text: winansi(label) });
        for line in wrap(&winansi(value), BODY, TEXT_W - label_w, max) {
            self.line(BODY, MARGIN + label_w, line);
        }
        self.y -= ROW_GAP;
    }

    /// Adds a rule, with `space` above and below it.
    fn rule(&mut self, space: f32) {
        self.y -= space;
        self.rules.push(self.y);
        self.y -= space;
    }

    /// The height taken so far.
    fn height(&self) -> f32 {
        -self.y
    }

    /// Puts the block's lines and rules on `page` with its top at `top`.
    fn place(self, page: &mut Page, top: f32) {
        page.lines.extend(self.lines.into_iter().map(|l| Line { y: l.y + top, ..l }));
        page.rules.extend(self.rules.into_iter().map(|y| y + top));
    }
}

/// Lays the page out: blocks from the top, the footer at the bottom, the image between them as
/// large as its box and the space left allow.
fn layout(r: &ReportPdf, image: Option<&JpegInfo>) -> Page {
    let mec = diameter(r.mec_diameter_mm);
    let minor = diameter(r.minor_diameter_mm);
    let patient_id_label = if r.patient_name.is_some() { "Patient ID:" } else { "Patient ID (pseudonym):" };
    let reason = (!r.reason.trim().is_empty()).then_some(r.reason);
    let mut exam: Vec<(&str, &str, usize)> = Vec::new();
    if let Some(name) = r.patient_name {
        exam.push(("Patient name:", name, max_lines::SHORT));
    }
    exam.push((patient_id_label, r.patient_id, max_lines::SHORT));
    if let Some(accession) = r.accession_number.filter(|a| !a.trim().is_empty()) {
        exam.push(("Accession number:", accession, max_lines::SHORT));
    }
    exam.push(("Exam ID:", r.exam_id, max_lines::SHORT));
    exam.push(("Exam time:", r.exam_time, max_lines::ONE));
    exam.push(("Outcome:", r.outcome, max_lines::ONE));
    if let Some(reason) = reason {
        exam.push(("Reason:", reason, max_lines::SHORT));
    }
    let result: [(&str, &str, usize); 5] = [
        ("Enclosing-circle diameter:", &mec, max_lines::ONE),
        ("Obliquity-corrected diameter:", &minor, max_lines::ONE),
        ("Classification:", r.classification, max_lines::SHORT),
        ("Recommendation:", r.recommendation, max_lines::RECOMMENDATION),
        ("Guideline:", r.guideline, max_lines::GUIDELINE),
    ];
    let label_w =
        exam.iter().chain(&result).map(|(label, _, _)| LABEL.width(&winansi(label))).fold(0.0, f32::max) + 12.0;

    let mut head = Block::default();
    head.paragraph(TITLE, r.title, max_lines::TITLE);
    if let Some(institution) = r.institution.filter(|i| !i.trim().is_empty()) {
        head.paragraph(SUBTITLE, institution, max_lines::ONE);
    }
    head.rule(6.0);
    head.y -= 6.0;
    head.line(HEADING, MARGIN, winansi("Patient and exam"));
    for (label, value, max) in exam {
        head.row(label_w, label, value, max);
    }

    let mut results = Block::default();
    results.line(HEADING, MARGIN, winansi("Result"));
    for (label, value, max) in result {
        results.row(label_w, label, value, max);
    }

    let mut footer = Block::default();
    footer.rule(0.0);
    footer.y -= 8.0;
    footer.paragraph(FOOTER_BOLD, "Automated screening result: to be confirmed by a physician.", max_lines::ONE);
    footer.paragraph(FOOTER, &format!("Device: {}", r.device), max_lines::ONE);
    footer.paragraph(FOOTER, &format!("Software: {}", r.software_version), max_lines::ONE);
    footer.paragraph(FOOTER, r.generated, max_lines::ONE);

    let top = PAGE_H - MARGIN;
    let footer_top = MARGIN + footer.height();
    let mut page = Page::default();
    let mut y = top - head.height() - GAP;
    match image {
        Some(info) => {
            let room = y - CAPTION.leading - GAP - results.height() - GAP - footer_top;
            let (w, h) = (f32::from(info.width), f32::from(info.height));
            let scale = (IMAGE_MAX_W / w).min(IMAGE_MAX_H.min(room).max(0.0) / h);
            let (w, h) = (w * scale, h * scale);
            page.image = Some(Placed { x: (PAGE_W - w) / 2.0, y: y - h, w, h });
            y -= h + 3.0;
            let caption = winansi("Best frame, with the measurement overlay");
            let x = (PAGE_W - CAPTION.width(&caption)) / 2.0;
            page.lines.push(Line { style: CAPTION, x, y: y - CAPTION.size, text: caption });
            y -= CAPTION.leading;
        }
        None => {
            page.lines.push(Line { style: BODY, x: MARGIN, y: y - BODY.size, text: winansi(NO_IMAGE) });
            y -= BODY.leading;
        }
    }
    head.place(&mut page, top);
    results.place(&mut page, y - GAP);
    footer.place(&mut page, footer_top);
    page
}

/// The line in the image's place when the exam kept no best frame.
const NO_IMAGE: &str = "No image: the exam measured nothing";

/// A diameter with one decimal, or "not measured".
fn diameter(mm: Option<f64>) -> String {
    match mm {
        Some(mm) if mm.is_finite() => format!("{mm:.1} mm"),
        _ => "not measured".to_string(),
    }
}

/// Wraps WinAnsi `text` into lines no wider than `width` in `style`, breaking at spaces (and
/// inside a word too long for a line), at most `max` lines: the last of those then ends in "…".
fn wrap(text: &[u8], style: Style, width: f32, max: usize) -> Vec<Vec<u8>> {
    let space = style.width(b" ");
    let mut lines: Vec<Vec<u8>> = Vec::new();
    let mut line: Vec<u8> = Vec::new();
    let mut line_w = 0.0;
    for word in text.split(|&b| b == b' ').filter(|w| !w.is_empty()) {
        let word_w = style.width(word);
        if line.is_empty() && word_w <= width {
            line.extend_from_slice(word);
            line_w = word_w;
            continue;
        }
        if !line.is_empty() && line_w + space + word_w <= width {
            line.push(b' ');
            line.extend_from_slice(word);
            line_w += space + word_w;
            continue;
        }
        if !line.is_empty() {
            lines.push(std::mem::take(&mut line));
        }
        let mut rest = word;
        while style.width(rest) > width {
            // As many bytes as fit; at least one, so that this ends.
            let mut n = 1;
            while n < rest.len() && style.width(&rest[..=n]) <= width {
                n += 1;
            }
            lines.push(rest[..n].to_vec());
            rest = &rest[n..];
        }
        line.extend_from_slice(rest);
        line_w = style.width(rest);
    }
    if !line.is_empty() || lines.is_empty() {
        lines.push(line);
    }
    if lines.len() > max {
        lines.truncate(max.max(1));
        if let Some(last) = lines.last_mut() {
            let ellipsis = style.width(&[ELLIPSIS]);
            while !last.is_empty() && style.width(last) + ellipsis > width {
                last.pop();
            }
            while last.last() == Some(&b' ') {
                last.pop();
            }
            last.push(ELLIPSIS);
        }
    }
    lines
}

/// Encodes `text` for a WinAnsiEncoding font: Latin-1 and the Windows-1252 extras as they are,
/// whitespace as a space, combining accents and invisible characters dropped, a few others
/// spelt in ASCII ("≥" → ">="), anything else '?'.
fn winansi(text: &str) -> Vec<u8> {
    let mut out = Vec::with_capacity(text.len());
    for c in text.chars() {
        match c {
            ' '..='~' => out.push(c as u8),
            '\u{ad}' | '\u{300}'..='\u{36f}' | '\u{200b}'..='\u{200d}' | '\u{2060}' | '\u{feff}' => {}
            '\u{a0}'..='\u{ff}' => out.push(c as u8),
            c if c.is_whitespace() => out.push(b' '),
            c => match windows_1252(c) {
                Some(b) => out.push(b),
                None => out.extend_from_slice(ascii_spelling(c)),
            },
        }
    }
    out
}

/// The Windows-1252 code of a character it has in 0x80–0x9F.
fn windows_1252(c: char) -> Option<u8> {
    Some(match c {
        '€' => 0x80,
        '‚' => 0x82,
        'ƒ' => 0x83,
        '„' => 0x84,
        '…' => 0x85,
        '†' => 0x86,
        '‡' => 0x87,
        'ˆ' => 0x88,
        '‰' => 0x89,
        'Š' => 0x8a,
        '‹' => 0x8b,
        'Œ' => 0x8c,
        'Ž' => 0x8e,
        '\u{2018}' => 0x91,
        '\u{2019}' => 0x92,
        '\u{201c}' => 0x93,
        '\u{201d}' => 0x94,
        '•' => 0x95,
        '–' => 0x96,
        '—' | '―' => 0x97,
        '˜' => 0x98,
        '™' => 0x99,
        'š' => 0x9a,
        '›' => 0x9b,
        'œ' => 0x9c,
        'ž' => 0x9e,
        'Ÿ' => 0x9f,
        'μ' => 0xb5,
        '∙' | '⋅' => 0xb7,
        _ => return None,
    })
}

/// How to write a character WinAnsi lacks: an ASCII spelling, or '?'.
fn ascii_spelling(c: char) -> &'static [u8] {
    match c {
        '≥' => b">=",
        '≤' => b"<=",
        '≠' => b"!=",
        '≈' | '∼' => b"~",
        '−' | '‐' | '‑' | '‒' => b"-",
        '→' => b"->",
        '←' => b"<-",
        '↔' => b"<->",
        '′' => b"'",
        '″' => b"\"",
        '⁄' | '∕' => b"/",
        _ => b"?",
    }
}

/// Helvetica's advance widths (1/1000 em) for WinAnsi codes 32–255, from the AFM metrics of
/// URW's metric-compatible Nimbus Sans (Debian fonts-urw-base35); the six codes WinAnsi leaves
/// undefined (127, 129, 141, 143, 144, 157), never written, count as 1000.
#[rustfmt::skip]
const HELVETICA_WIDTHS: [u16; 224] = [
    278, 278, 355, 556, 556, 889, 667, 191, 333, 333, 389, 584, 278, 333, 278, 278,
    556, 556, 556, 556, 556, 556, 556, 556, 556, 556, 278, 278, 584, 584, 584, 556,
    1015, 667, 667, 722, 722, 667, 611, 778, 722, 278, 500, 667, 556, 833, 722, 778,
    667, 778, 722, 667, 611, 722, 667, 944, 667, 667, 611, 278, 278, 278, 469, 556,
    333, 556, 556, 500, 556, 556, 278, 556, 556, 222, 222, 500, 222, 833, 556, 556,
    556, 556, 333, 500, 278, 556, 500, 722, 500, 500, 500, 334, 260, 334, 584, 1000,
    556, 1000, 222, 556, 333, 1000, 556, 556, 333, 1000, 667, 333, 1000, 1000, 611, 1000,
    1000, 222, 222, 333, 333, 350, 556, 1000, 333, 1000, 500, 333, 944, 1000, 500, 667,
    278, 333, 556, 556, 556, 556, 260, 556, 333, 737, 370, 556, 584, 333, 737, 333,
    400, 584, 333, 333, 333, 556, 537, 278, 333, 333, 365, 556, 834, 834, 834, 611,
    667, 667, 667, 667, 667, 667, 1000, 722, 667, 667, 667, 667, 278, 278, 278, 278,
    722, 722, 778, 778, 778, 778, 778, 584, 778, 722, 722, 722, 722, 667, 667, 611,
    556, 556, 556, 556, 556, 556, 889, 500, 556, 556, 556, 556, 278, 278, 278, 278,
    556, 556, 556, 556, 556, 556, 556, 584, 611, 556, 556, 556, 556, 500, 556, 500,
];

/// Helvetica-Bold's advance widths, as [`HELVETICA_WIDTHS`].
#[rustfmt::skip]
const HELVETICA_BOLD_WIDTHS: [u16; 224] = [
    278, 333, 474, 556, 556, 889, 722, 238, 333, 333, 389, 584, 278, 333, 278, 278,
    556, 556, 556, 556, 556, 556, 556, 556, 556, 556, 333, 333, 584, 584, 584, 611,
    975, 722, 722, 722, 722, 667, 611, 778, 722, 278, 556, 722, 611, 833, 722, 778,
    667, 778, 722, 667, 611, 722, 667, 944, 667, 667, 611, 333, 278, 333, 584, 556,
    333, 556, 611, 556, 611, 556, 333, 611, 611, 278, 278, 556, 278, 889, 611, 611,
    611, 611, 389, 556, 333, 611, 556, 778, 556, 556, 500, 389, 280, 389, 584, 1000,
    556, 1000, 278, 556, 500, 1000, 556, 556, 333, 1000, 667, 333, 1000, 1000, 611, 1000,
    1000, 278, 278, 500, 500, 350, 556, 1000, 333, 1000, 556, 333, 944, 1000, 500, 667,
    278, 333, 556, 556, 556, 556, 280, 556, 333, 737, 370, 556, 584, 333, 737, 333,
    400, 584, 333, 333, 333, 611, 556, 278, 333, 333, 365, 556, 834, 834, 834, 611,
    722, 722, 722, 722, 722, 722, 1000, 722, 667, 667, 667, 667, 278, 278, 278, 278,
    722, 722, 778, 778, 778, 778, 778, 584, 778, 722, 722, 722, 722, 667, 667, 611,
    556, 556, 556, 556, 556, 556, 889, 556, 556, 556, 556, 556, 278, 278, 278, 278,
    611, 611, 611, 611, 611, 611, 611, 584, 611, 611, 611, 611, 611, 556, 611, 556,
];

#[cfg(test)]
mod tests {
    use super::*;
    use std::process::Command;

    /// A 64 × 48 RGB baseline JPEG (a bright ring and a red diagonal on a dark field), made once
    /// with jpeg-encoder 0.7.1 (`Encoder::new(&mut out, 40).encode(&rgb, 64, 48, ColorType::Rgb)`)
    /// in a throwaway project.
    #[rustfmt::skip]
    const RGB_JPEG: &[u8] = &[
        0xff, 0xd8, 0xff, 0xe0, 0x00, 0x10, 0x4a, 0x46, 0x49, 0x46, 0x00, 0x01, 0x02, 0x00, 0x00, 0x01, 0x00, 0x01, 0x00, 0x00,
        0xff, 0xc0, 0x00, 0x11, 0x08, 0x00, 0x30, 0x00, 0x40, 0x03, 0x00, 0x22, 0x00, 0x01, 0x11, 0x01, 0x02, 0x11, 0x01, 0xff,
        0xdb, 0x00, 0x43, 0x00, 0x14, 0x0e, 0x0f, 0x12, 0x0f, 0x0d, 0x14, 0x12, 0x10, 0x12, 0x17, 0x15, 0x14, 0x18, 0x1e, 0x32,
        0x21, 0x1e, 0x1c, 0x1c, 0x1e, 0x3d, 0x2c, 0x2e, 0x24, 0x32, 0x49, 0x40, 0x4c, 0x4b, 0x47, 0x40, 0x46, 0x45, 0x50, 0x5a,
        0x73, 0x62, 0x50, 0x55, 0x6d, 0x56, 0x45, 0x46, 0x64, 0x88, 0x65, 0x6d, 0x77, 0x7b, 0x81, 0x82, 0x81, 0x4e, 0x60, 0x8d,
        0x97, 0x8c, 0x7d, 0x96, 0x73, 0x7e, 0x81, 0x7c, 0xff, 0xdb, 0x00, 0x43, 0x01, 0x15, 0x17, 0x17, 0x1e, 0x1a, 0x1e, 0x3b,
        0x21, 0x21, 0x3b, 0x7c, 0x53, 0x46, 0x53, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c,
        0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c,
        0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0xff, 0xc4, 0x00,
        0x1f, 0x00, 0x00, 0x01, 0x05, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x01,
        0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x0a, 0x0b, 0xff, 0xc4, 0x00, 0xb5, 0x10, 0x00, 0x02, 0x01, 0x03, 0x03,
        0x02, 0x04, 0x03, 0x05, 0x05, 0x04, 0x04, 0x00, 0x00, 0x01, 0x7d, 0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05, 0x12, 0x21,
        0x31, 0x41, 0x06, 0x13, 0x51, 0x61, 0x07, 0x22, 0x71, 0x14, 0x32, 0x81, 0x91, 0xa1, 0x08, 0x23, 0x42, 0xb1, 0xc1, 0x15,
        0x52, 0xd1, 0xf0, 0x24, 0x33, 0x62, 0x72, 0x82, 0x09, 0x0a, 0x16, 0x17, 0x18, 0x19, 0x1a, 0x25, 0x26, 0x27, 0x28, 0x29,
        0x2a, 0x34, 0x35, 0x36, 0x37, 0x38, 0x39, 0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49, 0x4a, 0x53, 0x54, 0x55, 0x56,
        0x57, 0x58, 0x59, 0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69, 0x6a, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a,
        0x83, 0x84, 0x85, 0x86, 0x87, 0x88, 0x89, 0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4,
        0xa5, 0xa6, 0xa7, 0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3, 0xc4, 0xc5, 0xc6,
        0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xd9, 0xda, 0xe1, 0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7,
        0xe8, 0xe9, 0xea, 0xf1, 0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8, 0xf9, 0xfa, 0xff, 0xc4, 0x00, 0x1f, 0x01, 0x00, 0x03,
        0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x01, 0x02, 0x03, 0x04, 0x05,
        0x06, 0x07, 0x08, 0x09, 0x0a, 0x0b, 0xff, 0xc4, 0x00, 0xb5, 0x11, 0x00, 0x02, 0x01, 0x02, 0x04, 0x04, 0x03, 0x04, 0x07,
        0x05, 0x04, 0x04, 0x00, 0x01, 0x02, 0x77, 0x00, 0x01, 0x02, 0x03, 0x11, 0x04, 0x05, 0x21, 0x31, 0x06, 0x12, 0x41, 0x51,
        0x07, 0x61, 0x71, 0x13, 0x22, 0x32, 0x81, 0x08, 0x14, 0x42, 0x91, 0xa1, 0xb1, 0xc1, 0x09, 0x23, 0x33, 0x52, 0xf0, 0x15,
        0x62, 0x72, 0xd1, 0x0a, 0x16, 0x24, 0x34, 0xe1, 0x25, 0xf1, 0x17, 0x18, 0x19, 0x1a, 0x26, 0x27, 0x28, 0x29, 0x2a, 0x35,
        0x36, 0x37, 0x38, 0x39, 0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49, 0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59,
        0x5a, 0x63, 0x64, 0x65, 0x66, 0x67, 0x68, 0x69, 0x6a, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x82, 0x83, 0x84,
        0x85, 0x86, 0x87, 0x88, 0x89, 0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5, 0xa6,
        0xa7, 0xa8, 0xa9, 0xaa, 0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3, 0xc4, 0xc5, 0xc6, 0xc7, 0xc8,
        0xc9, 0xca, 0xd2, 0xd3, 0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xd9, 0xda, 0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea,
        0xf2, 0xf3, 0xf4, 0xf5, 0xf6, 0xf7, 0xf8, 0xf9, 0xfa, 0xff, 0xda, 0x00, 0x0c, 0x03, 0x00, 0x00, 0x01, 0x11, 0x02, 0x11,
        0x00, 0x3f, 0x00, 0xe6, 0x01, 0x20, 0xe4, 0x1c, 0x11, 0x56, 0x78, 0xba, 0x5e, 0xc2, 0x60, 0x3f, 0xef, 0xbf, 0xfe, 0xbd,
        0x56, 0xa0, 0x12, 0x0e, 0x41, 0xc1, 0x14, 0x9a, 0x2a, 0x32, 0xb6, 0x8f, 0x60, 0x20, 0x83, 0x82, 0x30, 0x45, 0x15, 0xa7,
        0x69, 0x68, 0x2f, 0xd4, 0x4f, 0x3a, 0xc9, 0x1c, 0x28, 0xe1, 0x65, 0x95, 0x17, 0x39, 0xff, 0x00, 0xeb, 0xff, 0x00, 0x2c,
        0x8f, 0x61, 0x5b, 0x0f, 0x73, 0xe1, 0xfd, 0x30, 0x08, 0x16, 0x05, 0xba, 0x61, 0xf7, 0x98, 0x20, 0x90, 0xe7, 0x03, 0xa9,
        0x3c, 0x7e, 0x5e, 0xfd, 0x28, 0x4c, 0x25, 0x1b, 0x6a, 0xb6, 0x39, 0x4a, 0x2b, 0xa9, 0x87, 0x51, 0xd0, 0x6f, 0x40, 0x86,
        0x7b, 0x24, 0xb7, 0x2c, 0x06, 0x49, 0x8c, 0x28, 0x07, 0x23, 0x80, 0xcb, 0xc8, 0xfa, 0xf1, 0x59, 0xfa, 0xe6, 0x84, 0xfa,
        0x6e, 0x26, 0x80, 0xb4, 0x96, 0xc7, 0x00, 0x93, 0xd5, 0x0f, 0xbf, 0xb7, 0xbf, 0xe1, 0xf5, 0x64, 0x98, 0xd4, 0x51, 0x45,
        0x00, 0x14, 0x51, 0x45, 0x00, 0x75, 0x77, 0x4f, 0xfd, 0x99, 0xe1, 0x38, 0x05, 0xb8, 0xc3, 0x5c, 0x05, 0x0c, 0xdc, 0x67,
        0x2c, 0x32, 0x4f, 0x4e, 0x78, 0xe3, 0xf2, 0xf4, 0xae, 0x77, 0x8b, 0xa5, 0xec, 0x26, 0x03, 0xfe, 0xfb, 0xff, 0x00, 0xeb,
        0xd7, 0x41, 0xa9, 0x42, 0x2f, 0x7c, 0x2b, 0x69, 0x34, 0x00, 0x39, 0x81, 0x14, 0x93, 0xb4, 0xe4, 0x00, 0x36, 0xb0, 0x1f,
        0x8f, 0x5f, 0xa5, 0x72, 0xc0, 0x90, 0x72, 0x0e, 0x08, 0xa4, 0xd1, 0x51, 0x95, 0xb4, 0x7b, 0x01, 0x04, 0x1c, 0x11, 0x82,
        0x2b, 0xac, 0xf0, 0xe4, 0xa7, 0x52, 0xd2, 0xee, 0x6c, 0x2e, 0xb2, 0xe8, 0x80, 0x28, 0x63, 0x82, 0x42, 0x9c, 0xe0, 0x0e,
        0x3b, 0x11, 0x91, 0xff, 0x00, 0xd6, 0xae, 0x73, 0x8b, 0xa5, 0xec, 0x26, 0x03, 0xfe, 0xfb, 0xff, 0x00, 0xeb, 0xd7, 0x41,
        0xe1, 0x48, 0x3e, 0xcb, 0x6b, 0x75, 0x7d, 0x70, 0xa1, 0x13, 0x18, 0x0c, 0x54, 0xe4, 0x05, 0xc9, 0x6e, 0xdd, 0x3a, 0x74,
        0xee, 0x3d, 0xa8, 0x4c, 0x25, 0x1b, 0x6a, 0xb6, 0x39, 0x6a, 0x28, 0xa2, 0x99, 0x21, 0x45, 0x14, 0x50, 0x06, 0xcf, 0x87,
        0xf5, 0xaf, 0xec, 0xd9, 0x0c, 0x33, 0x8c, 0xdb, 0x48, 0xd9, 0x24, 0x0e, 0x50, 0xfa, 0xfb, 0x8f, 0x6f, 0xf2, 0x74, 0xe5,
        0xf0, 0xf5, 0x8e, 0xa4, 0x7e, 0xd3, 0xa7, 0xdd, 0x08, 0xd1, 0xce, 0x59, 0x55, 0x77, 0x28, 0x38, 0x1c, 0x01, 0x91, 0xb7,
        0xe9, 0xef, 0xda, 0xb9, 0x3a, 0x28, 0x03, 0xa9, 0x83, 0xc2, 0xf0, 0x5a, 0xed, 0x9e, 0xfe, 0xf0, 0x6c, 0x50, 0x0b, 0x01,
        0xf2, 0x00, 0x72, 0x3f, 0x88, 0x9e, 0x9d, 0xbb, 0x1a, 0xa7, 0xa8, 0x5f, 0xc7, 0x34, 0x53, 0x58, 0xe9, 0xf3, 0x16, 0xb7,
        0x62, 0x18, 0x07, 0x5c, 0x7b, 0x90, 0x09, 0xe7, 0x19, 0xc7, 0xe5, 0xf5, 0x27, 0x0a, 0x80, 0x48, 0x39, 0x07, 0x04, 0x52,
        0x68, 0xa8, 0xca, 0xda, 0x3d, 0x80, 0x82, 0x0e, 0x08, 0xc1, 0x14, 0x55, 0x9e, 0x2e, 0x97, 0xb0, 0x98, 0x0f, 0xfb, 0xef,
        0xff, 0x00, 0xaf, 0x55, 0x88, 0x20, 0xe0, 0x8c, 0x11, 0x42, 0x61, 0x28, 0xdb, 0x55, 0xb1, 0xff, 0xd9,
    ];

    /// A 16 × 16 grey baseline JPEG (a horizontal gradient), made the same way with
    /// `ColorType::Luma`.
    #[rustfmt::skip]
    const GREY_JPEG: &[u8] = &[
        0xff, 0xd8, 0xff, 0xe0, 0x00, 0x10, 0x4a, 0x46, 0x49, 0x46, 0x00, 0x01, 0x02, 0x00, 0x00, 0x01, 0x00, 0x01, 0x00, 0x00,
        0xff, 0xc0, 0x00, 0x0b, 0x08, 0x00, 0x10, 0x00, 0x10, 0x01, 0x00, 0x11, 0x00, 0xff, 0xdb, 0x00, 0x43, 0x00, 0x14, 0x0e,
        0x0f, 0x12, 0x0f, 0x0d, 0x14, 0x12, 0x10, 0x12, 0x17, 0x15, 0x14, 0x18, 0x1e, 0x32, 0x21, 0x1e, 0x1c, 0x1c, 0x1e, 0x3d,
        0x2c, 0x2e, 0x24, 0x32, 0x49, 0x40, 0x4c, 0x4b, 0x47, 0x40, 0x46, 0x45, 0x50, 0x5a, 0x73, 0x62, 0x50, 0x55, 0x6d, 0x56,
        0x45, 0x46, 0x64, 0x88, 0x65, 0x6d, 0x77, 0x7b, 0x81, 0x82, 0x81, 0x4e, 0x60, 0x8d, 0x97, 0x8c, 0x7d, 0x96, 0x73, 0x7e,
        0x81, 0x7c, 0xff, 0xdb, 0x00, 0x43, 0x01, 0x15, 0x17, 0x17, 0x1e, 0x1a, 0x1e, 0x3b, 0x21, 0x21, 0x3b, 0x7c, 0x53, 0x46,
        0x53, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c,
        0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c,
        0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0x7c, 0xff, 0xc4, 0x00, 0x1f, 0x00, 0x00, 0x01, 0x05, 0x01,
        0x01, 0x01, 0x01, 0x01, 0x01, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07,
        0x08, 0x09, 0x0a, 0x0b, 0xff, 0xc4, 0x00, 0xb5, 0x10, 0x00, 0x02, 0x01, 0x03, 0x03, 0x02, 0x04, 0x03, 0x05, 0x05, 0x04,
        0x04, 0x00, 0x00, 0x01, 0x7d, 0x01, 0x02, 0x03, 0x00, 0x04, 0x11, 0x05, 0x12, 0x21, 0x31, 0x41, 0x06, 0x13, 0x51, 0x61,
        0x07, 0x22, 0x71, 0x14, 0x32, 0x81, 0x91, 0xa1, 0x08, 0x23, 0x42, 0xb1, 0xc1, 0x15, 0x52, 0xd1, 0xf0, 0x24, 0x33, 0x62,
        0x72, 0x82, 0x09, 0x0a, 0x16, 0x17, 0x18, 0x19, 0x1a, 0x25, 0x26, 0x27, 0x28, 0x29, 0x2a, 0x34, 0x35, 0x36, 0x37, 0x38,
        0x39, 0x3a, 0x43, 0x44, 0x45, 0x46, 0x47, 0x48, 0x49, 0x4a, 0x53, 0x54, 0x55, 0x56, 0x57, 0x58, 0x59, 0x5a, 0x63, 0x64,
        0x65, 0x66, 0x67, 0x68, 0x69, 0x6a, 0x73, 0x74, 0x75, 0x76, 0x77, 0x78, 0x79, 0x7a, 0x83, 0x84, 0x85, 0x86, 0x87, 0x88,
        0x89, 0x8a, 0x92, 0x93, 0x94, 0x95, 0x96, 0x97, 0x98, 0x99, 0x9a, 0xa2, 0xa3, 0xa4, 0xa5, 0xa6, 0xa7, 0xa8, 0xa9, 0xaa,
        0xb2, 0xb3, 0xb4, 0xb5, 0xb6, 0xb7, 0xb8, 0xb9, 0xba, 0xc2, 0xc3, 0xc4, 0xc5, 0xc6, 0xc7, 0xc8, 0xc9, 0xca, 0xd2, 0xd3,
        0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xd9, 0xda, 0xe1, 0xe2, 0xe3, 0xe4, 0xe5, 0xe6, 0xe7, 0xe8, 0xe9, 0xea, 0xf1, 0xf2, 0xf3,
        0xf4, 0xf5, 0xf6, 0xf7, 0xf8, 0xf9, 0xfa, 0xff, 0xda, 0x00, 0x08, 0x01, 0x00, 0x00, 0x00, 0x3f, 0x00, 0xc2, 0xd2, 0xbf,
        0x86, 0xbb, 0x3d, 0x2b, 0xf8, 0x6b, 0x8c, 0xd2, 0xbf, 0x86, 0xbb, 0x3d, 0x2b, 0xf8, 0x6b, 0xff, 0xd9,
    ];

    const RECOMMENDATION: &str = "Small aneurysm: rescreen with ultrasound every 12 months; refer to a vascular \
        service within two weeks if the diameter reaches 5.5 cm or grows by more than 1 cm in a year, and \
        advise the patient on smoking cessation and blood pressure control.";
    const GUIDELINE: &str = "Thresholds of DESIGN §7; intervals as the UK NHS AAA Screening Programme and the \
        2024 ESVS guideline";

    fn sample() -> ReportPdf<'static> {
        ReportPdf {
            title: "Abdominal aortic aneurysm screening",
            institution: Some("Example Vascular Screening Centre"),
            patient_name: Some("Müller, Jürgen"),
            patient_id: "PID-0042-7731",
            accession_number: Some("ACC-2026-000913"),
            exam_id: "ex-20261223-140312-3f9a",
            exam_time: "2026-12-23 14:03:12 UTC",
            outcome: "completed",
            reason: "",
            best_frame_jpeg: Some(RGB_JPEG),
            mec_diameter_mm: Some(31.24),
            minor_diameter_mm: Some(29.8),
            classification: "Small AAA (30–44 mm)",
            recommendation: RECOMMENDATION,
            guideline: GUIDELINE,
            device: "aorta cell AC-2 × UR5e, serial AC2-000117",
            software_version: "aorta 0.9.0 (gateway)",
            generated: "printed 2026-12-23 14:05 UTC by alice",
        }
    }

    /// The page's text, one string per line, decoded back from WinAnsi for Latin-1.
    fn texts(page: &Page) -> Vec<String> {
        page.lines.iter().map(|l| l.text.iter().map(|&b| char::from(b)).collect()).collect()
    }

    fn count(haystack: &[u8], needle: &[u8]) -> usize {
        haystack.windows(needle.len()).filter(|w| *w == needle).count()
    }

    #[test]
    fn a_report_is_one_pdf_page_with_the_jpeg_embedded_as_is() {
        let pdf = render(&sample()).unwrap();
        assert!(pdf.starts_with(b"%PDF-"));
        assert_eq!(count(&pdf, b"/Type /Page") - count(&pdf, b"/Type /Pages"), 1, "one page object");
        assert_eq!(count(&pdf, b"/Count 1"), 1);
        assert_eq!(count(&pdf, RGB_JPEG), 1, "the JPEG's bytes, unchanged");
        for key in [&b"/DCTDecode"[..], b"/DeviceRGB", b"/Width 64", b"/Height 48", b"/BitsPerComponent 8"] {
            assert_eq!(count(&pdf, key), 1, "{}", String::from_utf8_lossy(key));
        }
        for key in [&b"/BaseFont /Helvetica\n"[..], b"/BaseFont /Helvetica-Bold", b"/Type1"] {
            assert!(count(&pdf, key) >= 1, "{}", String::from_utf8_lossy(key));
        }
        assert_eq!(count(&pdf, b"/WinAnsiEncoding"), 2);
        assert_eq!(count(&pdf, b"/FontFile"), 0, "no embedded fonts");
    }

    #[test]
    fn a_grey_frame_is_device_gray() {
        let pdf = render(&ReportPdf { best_frame_jpeg: Some(GREY_JPEG), ..sample() }).unwrap();
        assert_eq!(count(&pdf, b"/DeviceGray"), 1);
        assert_eq!(count(&pdf, b"/DeviceRGB"), 0);
        assert_eq!(count(&pdf, b"/Width 16"), 1);
        assert_eq!(count(&pdf, GREY_JPEG), 1);
        assert_eq!(probe(GREY_JPEG).unwrap(), JpegInfo { width: 16, height: 16, grey: true });
        assert_eq!(probe(RGB_JPEG).unwrap(), JpegInfo { width: 64, height: 48, grey: false });
    }

    #[test]
    fn a_corrupt_jpeg_is_an_image_error_that_says_what_is_wrong() {
        let not_jpeg = ReportPdf { best_frame_jpeg: Some(b"GIF89a, not a JPEG at all"), ..sample() };
        let PdfError::Image(why) = render(&not_jpeg).unwrap_err();
        assert!(why.contains("headers") && why.contains("start bytes"), "{why}");
        let truncated = ReportPdf { best_frame_jpeg: Some(&RGB_JPEG[..100]), ..sample() };
        let err = render(&truncated).unwrap_err();
        assert!(err.to_string().starts_with("the best frame cannot be embedded: its JPEG headers"), "{err}");
        let PdfError::Image(why) = render(&ReportPdf { best_frame_jpeg: Some(&[]), ..sample() }).unwrap_err();
        assert!(!why.is_empty());
    }

    #[test]
    fn missing_diameters_and_frame_read_not_measured_and_no_image() {
        let report = ReportPdf {
            best_frame_jpeg: None,
            mec_diameter_mm: None,
            minor_diameter_mm: Some(f64::NAN),
            outcome: "aborted",
            reason: "operator e-stop — patient moved",
            ..sample()
        };
        let page = layout(&report, None);
        let texts = texts(&page);
        assert_eq!(texts.iter().filter(|t| *t == "not measured").count(), 2, "{texts:?}");
        assert!(texts.iter().any(|t| t == NO_IMAGE));
        assert!(texts.iter().any(|t| t == "operator e-stop \u{97} patient moved"), "{texts:?}");
        assert!(page.image.is_none());
        let pdf = render(&report).unwrap();
        assert_eq!(count(&pdf, b"(not measured)"), 2);
        assert_eq!(count(&pdf, b"/XObject"), 0);
        assert_eq!(count(&pdf, b"/DCTDecode"), 0);
        assert_eq!(diameter(Some(31.25)), "31.2 mm");
        assert_eq!(diameter(Some(29.96)), "30.0 mm");
    }

    #[test]
    fn the_pseudonym_flow_labels_the_id() {
        let page = layout(&ReportPdf { patient_name: None, accession_number: None, ..sample() }, None);
        let texts = texts(&page);
        assert!(texts.iter().any(|t| t == "Patient ID (pseudonym):"));
        assert!(!texts.iter().any(|t| t.starts_with("Patient name") || t.starts_with("Accession")));
    }

    #[test]
    fn text_is_written_as_winansi() {
        assert_eq!(winansi("DESIGN §7 — 3 × 4 ≥ 5 µm é €"), b"DESIGN \xa77 \x97 3 \xd7 4 >= 5 \xb5m \xe9 \x80");
        assert_eq!(winansi("a\tb\nc\u{202f}d"), b"a b c d");
        assert_eq!(winansi("Jose\u{301} \u{142}\u{f3}d\u{17a} 中"), b"Jose ?\xf3d? ?");
        assert_eq!(winansi("“quoted” ‘x’ –"), b"\x93quoted\x94 \x91x\x92 \x96");
        assert_eq!(winansi("(a) \\ b"), b"(a) \\ b");
    }

    #[test]
    fn long_text_wraps_within_the_width() {
        let width = TEXT_W - 150.0;
        let text = winansi(&RECOMMENDATION.repeat(2));
        let lines = wrap(&text, BODY, width, 100);
        assert!(lines.len() > 4, "{lines:?}");
        for line in &lines {
            assert!(BODY.width(line) <= width, "{} > {width}", BODY.width(line));
        }
        let words: Vec<&[u8]> = text.split(|&b| b == b' ').filter(|w| !w.is_empty()).collect();
        let joined = lines.join(&b' ');
        let wrapped: Vec<&[u8]> = joined.split(|&b| b == b' ').collect();
        assert_eq!(wrapped, words, "every word, in order, none broken");

        let long_word = vec![b'W'; 200];
        let lines = wrap(&long_word, BODY, width, 100);
        assert!(lines.len() > 1);
        assert!(lines.iter().all(|l| BODY.width(l) <= width));
        assert_eq!(lines.concat(), long_word);

        let capped = wrap(&text, BODY, width, 3);
        assert_eq!(capped.len(), 3);
        assert_eq!(capped[2].last(), Some(&ELLIPSIS));
        assert!(capped.iter().all(|l| BODY.width(l) <= width));
        assert_eq!(wrap(b"", BODY, width, 3), vec![Vec::<u8>::new()]);
    }

    #[test]
    fn the_fullest_report_still_fits_the_page() {
        let long = "a rather long piece of text that goes on and on ".repeat(20);
        let report = ReportPdf {
            title: &long,
            institution: Some(&long),
            patient_name: Some(&long),
            patient_id: &long,
            accession_number: Some(&long),
            exam_id: &long,
            exam_time: &long,
            outcome: &long,
            reason: &long,
            mec_diameter_mm: Some(123456789.0),
            minor_diameter_mm: Some(-0.04),
            classification: &long,
            recommendation: &long,
            guideline: &long,
            device: &long,
            software_version: &long,
            generated: &long,
            ..sample()
        };
        // A tall frame wants all of its box.
        let tall = JpegInfo { width: 100, height: 400, grey: true };
        for image in [Some(&tall), None] {
            let page = layout(&report, image);
            let footer_top = page.rules.iter().copied().fold(f32::MAX, f32::min);
            for line in &page.lines {
                let right = line.x + line.style.width(&line.text);
                assert!(line.x >= MARGIN - 0.01 && right <= PAGE_W - MARGIN + 0.01, "{line:?} ends at {right}");
                assert!(line.y + line.style.size <= PAGE_H - MARGIN + 0.01, "{line:?}");
                assert!(line.y >= MARGIN, "{line:?}");
                let in_footer = line.style == FOOTER || line.style == FOOTER_BOLD;
                assert!(in_footer || line.y - 0.25 * line.style.size > footer_top, "{line:?} in the footer");
            }
            if let Some(placed) = page.image {
                assert!(placed.h > 100.0, "{placed:?}");
                assert!((placed.w / placed.h - 0.25).abs() < 1e-4, "keeps its aspect ratio");
                let below: Vec<_> = page.lines.iter().filter(|l| l.y < placed.y).collect();
                assert!(below.iter().all(|l| l.y + l.style.size < placed.y), "nothing overlaps the image");
                assert!(
                    page.lines
                        .iter()
                        .filter(|l| l.y > placed.y)
                        .all(|l| l.y - 0.25 * l.style.size > placed.y + placed.h),
                    "nothing overlaps the image"
                );
            }
        }
    }

    #[test]
    fn the_frame_keeps_its_aspect_ratio_in_an_80_mm_box() {
        let page = layout(&sample(), Some(&JpegInfo { width: 640, height: 480, grey: false }));
        let placed = page.image.unwrap();
        assert!((placed.w - 80.0 * MM).abs() < 0.01, "{placed:?}");
        assert!((placed.w / placed.h - 4.0 / 3.0).abs() < 1e-4);
        assert!((placed.x + placed.w / 2.0 - PAGE_W / 2.0).abs() < 0.01, "centred");
    }

    /// Runs a poppler tool, failing the test if it is missing; returns its stdout.
    fn poppler(tool: &str, args: &[&std::ffi::OsStr]) -> String {
        let out = Command::new(tool).args(args).output().unwrap_or_else(|e| {
            panic!("cannot run `{tool}` ({e}): install poppler-utils (apt-get install poppler-utils) for this test")
        });
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{tool} failed: {stderr}");
        assert!(stderr.trim().is_empty(), "{tool} complained: {stderr}");
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    #[test]
    fn poppler_reads_renders_and_extracts_the_page() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("report.pdf");
        std::fs::write(&path, render(&sample()).unwrap()).unwrap();
        let pdf = path.as_os_str();

        let info = poppler("pdfinfo", &[pdf]);
        let field = |name: &str| {
            info.lines()
                .find_map(|l| l.strip_prefix(name))
                .map(str::trim)
                .unwrap_or_else(|| panic!("no {name} in {info}"))
        };
        assert_eq!(field("Pages:"), "1");
        assert_eq!(field("Page size:"), "595.28 x 841.89 pts (A4)");
        assert_eq!(field("Title:"), "Abdominal aortic aneurysm screening \u{2014} ex-20261223-140312-3f9a");

        let text = poppler("pdftotext", &["-layout".as_ref(), pdf, "-".as_ref()]);
        for needle in [
            "Abdominal aortic aneurysm screening",
            "Müller, Jürgen",
            "PID-0042-7731",
            "ACC-2026-000913",
            "ex-20261223-140312-3f9a",
            "2026-12-23 14:03:12 UTC",
            "31.2 mm",
            "29.8 mm",
            "Small AAA (30–44 mm)",
            "DESIGN §7",
            "AC-2 × UR5e",
            "Automated screening result: to be confirmed by a physician.",
            "printed 2026-12-23 14:05 UTC by alice",
        ] {
            assert!(text.contains(needle), "no {needle:?} in\n{text}");
        }
        let words: Vec<&str> = text.split_whitespace().collect();
        for word in RECOMMENDATION.split_whitespace().chain(GUIDELINE.split_whitespace()) {
            assert!(words.contains(&word), "no {word:?} in\n{text}");
        }
        assert!(text.lines().filter(|l| l.contains("Recommendation:")).all(|l| !l.contains("control.")), "it wraps");

        let prefix = dir.path().join("page");
        poppler(
            "pdftoppm",
            &["-r".as_ref(), "50".as_ref(), "-png".as_ref(), "-singlefile".as_ref(), pdf, prefix.as_os_str()],
        );
        let png = std::fs::read(dir.path().join("page.png")).unwrap();
        assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"));
    }

    #[test]
    fn mangled_jpegs_are_errors_or_embedded_never_panics() {
        // A fixed linear congruential generator: the same mangling every run.
        let mut seed: u64 = 0x1234_5678;
        let mut next = move || {
            seed = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            (seed >> 33) as usize
        };
        for base in [RGB_JPEG, GREY_JPEG] {
            for _ in 0..2000 {
                let mut jpeg = base.to_vec();
                for _ in 0..1 + next() % 4 {
                    let i = next() % jpeg.len();
                    jpeg[i] = next() as u8;
                }
                if next() % 5 == 0 {
                    jpeg.truncate(next() % jpeg.len());
                }
                if let Ok(info) = probe(&jpeg) {
                    assert!(info.width > 0 && info.height > 0);
                    render(&ReportPdf { best_frame_jpeg: Some(&jpeg), ..sample() }).unwrap();
                }
            }
        }
        let PdfError::Image(why) = probe(b"\xff\xd8\xff\xd9").unwrap_err();
        assert_eq!(why, "its JPEG headers cannot be read: Premature End of image");
    }
}
