//! The data types that have queries, and the query messages' type names: `GET_`, `STT_`, `STP_` and
//! `RTS_` followed by the data type's suffix (the reference library spells TRANSFORM's `TRANS`).

/// The data types that have queries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DataType {
    /// IMAGE.
    Image,
    /// TRANSFORM (queries are spelled `GET_TRANS` etc. by the reference library).
    Transform,
    /// POSITION.
    Position,
    /// STATUS.
    Status,
    /// STRING.
    String,
    /// TDATA.
    TrackingData,
}

impl DataType {
    /// The message type name of the data itself.
    pub fn type_name(self) -> &'static str {
        match self {
            DataType::Image => "IMAGE",
            DataType::Transform => "TRANSFORM",
            DataType::Position => "POSITION",
            DataType::Status => "STATUS",
            DataType::String => "STRING",
            DataType::TrackingData => "TDATA",
        }
    }

    /// The suffix after `GET_`/`STT_`/`STP_`/`RTS_` that this implementation sends.
    pub(super) fn query_suffix(self) -> &'static str {
        match self {
            DataType::Transform => "TRANS",
            other => other.type_name(),
        }
    }

    fn from_query_suffix(suffix: &str) -> Option<Self> {
        Some(match suffix {
            "IMAGE" => DataType::Image,
            // The reference library writes GET_TRANS; the protocol table truncates GET_TRANSFORM to 12.
            "TRANS" | "TRANSFOR" => DataType::Transform,
            "POSITION" => DataType::Position,
            "STATUS" => DataType::Status,
            "STRING" => DataType::String,
            "TDATA" => DataType::TrackingData,
            _ => return None,
        })
    }

    /// Whether the protocol defines STT_/STP_/RTS_ for this type (STATUS and STRING have only GET_).
    pub fn has_streaming_queries(self) -> bool {
        !matches!(self, DataType::Status | DataType::String)
    }
}

/// Which query.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum QueryKind {
    /// `GET_`: send one message of the type.
    Get,
    /// `STT_`: start streaming.
    Start,
    /// `STP_`: stop streaming.
    Stop,
}

impl QueryKind {
    pub(super) fn prefix(self) -> &'static str {
        match self {
            QueryKind::Get => "GET_",
            QueryKind::Start => "STT_",
            QueryKind::Stop => "STP_",
        }
    }
}

pub(super) enum QueryOrRts {
    Query(QueryKind, DataType),
    Rts(DataType),
}

pub(super) fn decode_query(type_name: &str) -> Option<QueryOrRts> {
    let (prefix, suffix) = type_name.split_at_checked(4)?;
    let data = DataType::from_query_suffix(suffix)?;
    let kind = match prefix {
        "GET_" => QueryKind::Get,
        "STT_" if data.has_streaming_queries() => QueryKind::Start,
        "STP_" if data.has_streaming_queries() => QueryKind::Stop,
        "RTS_" if data.has_streaming_queries() => return Some(QueryOrRts::Rts(data)),
        _ => return None,
    };
    Some(QueryOrRts::Query(kind, data))
}
