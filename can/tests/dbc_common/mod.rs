//! DBC attribute look-ups shared by the drift test and the table generator.

use can_dbc::{
    AttributeDefinition, AttributeValue, AttributeValueType, Dbc, MessageId, NumericValue,
};

/// A DBC number as `f64`.
pub fn num(v: &NumericValue) -> f64 {
    match *v {
        NumericValue::Uint(u) => u as f64,
        NumericValue::Int(i) => i as f64,
        NumericValue::Double(d) => d,
    }
}

/// An integer attribute of a message (its default where the message has none).
pub fn attr_int(dbc: &Dbc, id: MessageId, name: &str) -> i64 {
    match dbc.resolved_message_attribute(id, name) {
        Some(AttributeValue::Uint(u)) => *u as i64,
        Some(AttributeValue::Int(i)) => *i,
        Some(AttributeValue::Double(d)) => *d as i64,
        other => panic!("attribute {name} of {id:?}: {other:?}"),
    }
}

/// The `GenMsgSendType` label of a message.
pub fn send_type_label(dbc: &Dbc, id: MessageId) -> String {
    let labels = dbc
        .attribute_definitions
        .iter()
        .find_map(|d| match d {
            AttributeDefinition::Message(n, AttributeValueType::Enum(v))
                if n == "GenMsgSendType" =>
            {
                Some(v.clone())
            }
            _ => None,
        })
        .expect("GenMsgSendType enum defined");
    match dbc.resolved_message_attribute(id, "GenMsgSendType") {
        Some(AttributeValue::Uint(i)) => labels[*i as usize].clone(),
        Some(AttributeValue::Int(i)) => labels[*i as usize].clone(),
        Some(AttributeValue::String(s)) => s.clone(),
        other => panic!("GenMsgSendType of {id:?}: {other:?}"),
    }
}
